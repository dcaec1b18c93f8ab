"""Bad input at every entry point: the CLI commands exit 2 with one ``error: ...`` line naming what and
where, and write nothing; the Python API raises the named errors of ``gpis_jax.errors``.

Decisions these tests pin down:
- inward normals are reoriented with a warning where the outside is certain (a closed mesh wound
  inward: its signed volume; a cloud whose normals point inward at most convex-hull points: all are
  flipped), and refused where it is not (a cloud whose hull normals are part inward, part outward);
- an object larger than 2 m without ``--scale`` is taken for a millimetre file: ``load_object``
  warns, planning and the ``gpis`` report refuse it (pass ``--scale 0.001``, or ``--scale 1``);
- coordinates farther than 1000 m from the origin (after scale) are refused as broken units.
"""

import os
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from gpis_jax import errors
from gpis_jax.errors import (ConfigError, GraspInputError, HandSpecError, MeshError, OptionError, OutputError,
                             PointCloudError, ResultExistsError, ValidationError)
from gpis_jax.objects import load_object
from gpis_jax.pipeline import fit_object
from hands.kinematics import load_hand
from planners.cli import main
from planners.config import load_config
from planners.sweep import run_sweep

ASSETS = Path(__file__).resolve().parents[1] / "hands" / "assets"
SPHERE = trimesh.creation.icosphere(subdivisions=2, radius=0.04)


@pytest.fixture(autouse=True)
def _no_compilation_cache(monkeypatch):
    monkeypatch.setenv("GPIS_GRASP_NO_CACHE", "1")


def _nothing_in(path: Path) -> bool:
    """No output at all: the path is absent, or an empty directory (no temp files either)."""
    return not path.exists() or (path.is_dir() and not any(path.rglob("*")))


def run_cli(capsys, argv, out: Path | None, *, match: str):
    """Run the CLI in-process; assert exit 2, one ``error: `` line on stderr matching ``match``,
    and nothing written in ``out``. Returns the error line."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        status = main([str(a) for a in argv])
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    errors_ = [line for line in lines if line.startswith("error: ")]
    assert status == 2, captured.err
    assert len(errors_) == 1, captured.err
    assert "\n" not in errors_[0] and "Traceback" not in captured.err
    assert re.search(match, errors_[0]), errors_[0]
    if out is not None:
        assert _nothing_in(out), sorted(str(p) for p in out.rglob("*"))
    return errors_[0]


# ------------------------------------------------------------------------------------ inputs


@pytest.fixture(scope="module")
def objects(tmp_path_factory):
    """Broken object files, made once: name -> path."""
    d = tmp_path_factory.mktemp("objects")
    made = {}

    def put(name, writer):
        path = d / name
        writer(path)
        made[name] = path

    points, normals = np.asarray(SPHERE.vertices), np.asarray(SPHERE.vertex_normals)
    cloud = np.hstack([points, normals])
    put("corrupt.stl", lambda p: p.write_bytes(b"solid x\n garbage \x00\x01\x02 endsolid"))
    put("corrupt.obj", lambda p: p.write_text("v 1 2\nf 1 2 9\n"))
    put("empty.obj", lambda p: p.write_text(""))
    put("empty.npy", lambda p: p.write_bytes(b""))
    put("huge.stl", lambda p: SPHERE.copy().apply_scale(1e12).export(p))
    put("mm.stl", lambda p: SPHERE.copy().apply_scale(1000.0).export(p))
    put("inward.stl", lambda p: _inverted(SPHERE).export(p))
    put("nan.npy", lambda p: np.save(p, np.where(np.arange(len(cloud))[:, None] == 3, np.nan, cloud)))
    put("inf.npy", lambda p: np.save(p, np.where(np.arange(len(cloud))[:, None] == 5, np.inf, cloud)))
    put("nan_normals.npz", lambda p: np.savez(p, points=points, normals=np.full_like(normals, np.nan)))
    put("three.npy", lambda p: np.save(p, cloud[:3]))
    put("identical.npy", lambda p: np.save(p, np.tile([[0.01, 0.02, 0.03, 0.0, 0.0, 1.0]], (50, 1))))
    put("huge.npy", lambda p: np.save(p, np.hstack([points * 1e200, normals])))
    put("inward.npy", lambda p: np.save(p, np.hstack([points, -normals])))
    put("mixed.npy", lambda p: np.save(p, np.hstack([points, np.where(points[:, :1] > 0.01, -normals, normals)])))
    put("wrong_shape.npy", lambda p: np.save(p, np.zeros((20, 4))))
    put("no_points.npz", lambda p: np.savez(p, xyz=points))
    put("unknown.xyz", lambda p: p.write_text("0 0 0\n"))
    return made


def _inverted(mesh):
    mesh = mesh.copy()
    mesh.invert()
    return mesh


BAD_OBJECTS = [  # file, error class, what the message must say
    ("corrupt.stl", MeshError, r"corrupt\.stl: file holds no geometry"),
    ("corrupt.obj", MeshError, r"corrupt\.obj: could not read as \.obj"),
    ("empty.obj", MeshError, r"empty\.obj: file is empty"),
    ("empty.npy", PointCloudError, r"empty\.npy: file is empty"),
    ("huge.stl", MeshError, r"huge\.stl: coordinates reach 4e\+10 m .*within 1000 m"),
    ("mm.stl", MeshError, r"mm\.stl: largest extent is 80 m.*millimetres.*--scale 0\.001"),
    ("nan.npy", PointCloudError, r"nan\.npy: points contain NaN/inf in rows \[3\]"),
    ("inf.npy", PointCloudError, r"inf\.npy: points contain NaN/inf in rows \[5\]"),
    ("nan_normals.npz", PointCloudError, r"nan_normals\.npz: normals contain NaN/inf"),
    ("three.npy", PointCloudError, r"three\.npy: 3 points given; need at least 10"),
    ("identical.npy", PointCloudError, r"identical\.npy: only 1 distinct points remain.*need at least 10"),
    ("huge.npy", PointCloudError, r"huge\.npy: coordinates reach .* m .*within 1000 m"),
    ("mixed.npy", PointCloudError, r"mixed\.npy: the file's normals are inconsistent.*drop them"),
    ("wrong_shape.npy", PointCloudError, r"wrong_shape\.npy: NPY array must have shape \(m, 3\).*\(20, 4\)"),
    ("no_points.npz", PointCloudError, r"no_points\.npz: NPZ needs key 'points'.*\['xyz'\]"),
    ("unknown.xyz", MeshError, r"unsupported file type '\.xyz'; supported: "),
]


@pytest.mark.parametrize("name,error,match", BAD_OBJECTS, ids=[b[0] for b in BAD_OBJECTS])
def test_bad_objects_are_refused_by_fit_object_and_the_sweep_and_gpis_commands(objects, tmp_path, capsys, name, error,
                                                                                 match):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(error, match=match):
            fit_object(str(objects[name]))
    for command in (["sweep", "--hand", "dora", "--poses", "4", "--quiet"], ["gpis"]):
        out = tmp_path / command[0]
        run_cli(capsys, command + ["--object", objects[name], "--out", out], out, match=f"^error: .*{match}")


def test_a_missing_object_names_the_built_ins(tmp_path, capsys):
    out = tmp_path / "out"
    run_cli(capsys, ["sweep", "--hand", "dora", "--object", "teapot", "--out", out], out,
            match=r"object file 'teapot' does not exist and not a built-in \(teacan, .*sphere, box\)")
    with pytest.raises(MeshError, match="teapot"):
        fit_object("teapot")


def test_a_mesh_wound_inward_is_reoriented_with_a_warning(objects):
    with pytest.warns(UserWarning, match=r"inward\.stl: .*320 faces flipped: signed volume was negative"):
        source = load_object(str(objects["inward.stl"]))
    assert source.mesh.volume > 0 and source.loader_path == "closed"


def test_a_cloud_with_inward_normals_is_flipped_with_a_warning(objects):
    with pytest.warns(UserWarning, match=r"inward\.npy: the file's normals point inward at 100% .*flipped"):
        source = load_object(str(objects["inward.npy"]))
    radial = source.points / np.linalg.norm(source.points, axis=1, keepdims=True)
    assert np.einsum("ij,ij->i", source.normals, radial).min() > 0.9  # outward now


def test_a_millimetre_mesh_as_metres_loads_with_a_warning_and_plans_with_an_explicit_scale(objects):
    with pytest.warns(UserWarning, match="extents look like millimetres"):
        load_object(str(objects["mm.stl"]))  # the loader only warns; planning refuses (BAD_OBJECTS)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        fitted = fit_object(str(objects["mm.stl"]), scale=0.001)
    assert float(fitted.report.p_max) < 0.1


@pytest.mark.parametrize("scale", ["0", "-1", "nan", "inf"])
def test_a_bad_scale_is_refused(tmp_path, capsys, scale):
    out = tmp_path / "out"
    run_cli(capsys, ["gpis", "--object", "sphere", "--scale", scale, "--out", out], out,
            match=r"^error: scale must be a positive finite number; got")
    with pytest.raises(ConfigError, match="scale must be a positive"):
        fit_object("sphere", scale=float(scale))


# ------------------------------------------------------------------------------------ hands


def _broken_hand(tmp_path: Path, toml=None, xml=None) -> Path:
    """A copy of the dora spec + MJCF with one substitution (``(pattern, replacement)``) in either."""
    text, model = (ASSETS / "dora.toml").read_text(), (ASSETS / "dora.xml").read_text()
    for sub, attr in ((toml, "text"), (xml, "model")):
        if sub is not None:
            before = text if attr == "text" else model
            after = re.sub(sub[0], sub[1], before, count=1)
            assert after != before, sub
            text, model = (after, model) if attr == "text" else (text, after)
    folder = tmp_path / "hand"
    folder.mkdir()
    (folder / "dora.toml").write_text(text)
    (folder / "dora.xml").write_text(model)
    return folder / "dora.toml"


BAD_HANDS = [
    ("missing_site", dict(toml=('tip_site = "left_tip"', 'tip_site = "left_nail"')),
     r"finger 'left': site 'left_nail' not in model; sites: left_tip, right_tip, middle_tip"),
    ("missing_joint", dict(toml=('"finger_left_back_joint",', '"finger_left_elbow_joint",')),
     r"finger 'left': joint 'finger_left_elbow_joint' not in model; joints: finger_left_back_joint"),
    ("inverted_limits", dict(xml=(r'<joint range="(-?[\d.]+) (-?[\d.]+)"', r'<joint range="\2 \1"')),
     r"MuJoCo cannot load .*dora\.xml: Error: range\[0\] should be smaller than range\[1\] in joint "
     r"Element name 'finger_left_back_joint'"),
    ("missing_key", dict(toml=(r'palm_body = "palm"\n', "")), r"missing key\(s\) 'palm_body'"),
    ("unknown_key", dict(toml=(r'palm_body = "palm"', 'palm_body = "palm"\npalm_colour = "red"')),
     r"unknown key\(s\) 'palm_colour'"),
    ("missing_mjcf", dict(toml=(r'mjcf = "dora.xml"', 'mjcf = "nowhere.xml"')), r"mjcf file .*nowhere\.xml not found"),
    ("broken_mjcf", dict(xml=(r"<worldbody>", "<worldbody><body")), r"MuJoCo cannot load|not valid"),
    ("q_star_outside", dict(toml=(r"q_star = \[0.3, 0.0, 0.4\]", "q_star = [3.0, 0.0, 0.4]")),
     r"q_star 3.0 for joint 'finger_left_back_joint' is outside its limits"),
]


@pytest.mark.parametrize("case,subs,match", BAD_HANDS, ids=[b[0] for b in BAD_HANDS])
def test_broken_hand_specs_are_refused_by_load_hand_and_every_command(tmp_path, capsys, case, subs, match):
    spec = _broken_hand(tmp_path, **subs)
    with pytest.raises(HandSpecError, match=match):
        load_hand(str(spec))
    out = tmp_path / "out"
    run_cli(capsys, ["sweep", "--hand", spec, "--object", "sphere", "--poses", "4", "--out", out], out, match=match)
    run_cli(capsys, ["hands", "list", spec], None, match=match)
    run_cli(capsys, ["hands", "show", spec, "--out", out / "hand.png"], out, match=match)


def test_an_unknown_hand_names_the_built_ins(tmp_path, capsys):
    out = tmp_path / "out"
    run_cli(capsys, ["sweep", "--hand", "robotiq", "--object", "sphere", "--out", out], out,
            match=r"hand spec 'robotiq' is neither a built-in hand nor an existing file; built-in hands: dora, allegro")
    with pytest.raises(HandSpecError, match="built-in hands: dora"):
        load_hand("robotiq")


# ------------------------------------------------------------------------------------ configs

BAD_CONFIGS = [
    ("unknown_key", "[planner]\nmax_stepz = 3\n", r"\[planner\]: unknown key\(s\) 'max_stepz'; valid keys: .*max_steps"),
    ("unknown_section", "[plannr]\nmax_steps = 3\n", r"unknown section\(s\) 'plannr'; valid sections: gpis, planner"),
    ("wrong_type_str", "[planner]\nmax_steps = 'many'\n", r"\[planner\] max_steps = 'many': expected int"),
    ("wrong_type_float", "[gpis]\nnum_samples = 60.5\n", r"\[gpis\] num_samples = 60.5: expected int"),
    ("wrong_type_bool", "[planner]\nalpha = true\n", r"\[planner\] alpha = True: expected float"),
    ("out_of_range", "[planner]\nalpha = -1.0\n", r"\[planner\] alpha must be >= 0"),
    ("bad_choice", "[gpis]\nkernel = 'matern'\n", r"\[gpis\] kernel must be 'thin_plate' or 'rbf', got 'matern'"),
    ("not_a_table", "planner = 3\n", r"\[planner\] must be a table, got int"),
    ("not_toml", "[planner\n", r"not valid TOML"),
]


@pytest.mark.parametrize("case,text,match", BAD_CONFIGS, ids=[b[0] for b in BAD_CONFIGS])
def test_bad_configs_are_refused_by_every_command_that_reads_one(tmp_path, capsys, case, text, match):
    config = tmp_path / "bad.toml"
    config.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(config)
    out = tmp_path / "out"
    for argv in (["sweep", "--hand", "dora", "--object", "sphere", "--out", out], ["gpis", "--object", "sphere", "--out", out],
                 ["tables", "--poses", "4", "--out", out]):
        run_cli(capsys, argv + ["--config", config], out, match=match)


def test_a_missing_config_file_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    run_cli(capsys, ["sweep", "--hand", "dora", "--object", "sphere", "--config", tmp_path / "none.toml", "--out", out],
            out, match=r"config file not found: .*none\.toml")


@pytest.mark.parametrize("flag,value,match", [
    ("--poses", "0", r"--poses 0: must be a positive perfect square.*e.g. 1, 4, 9"),
    ("--poses", "-4", r"--poses -4: must be a positive perfect square"),
    ("--poses", "5", r"--poses 5: must be a perfect square .*e\.g\. 4 or 9"),
    ("--poses", "399", r"--poses 399: must be a perfect square .*e\.g\. 361 or 400"),
    ("--max-steps", "0", r"\[planner\] max_steps must be >= 1"),
    ("--samples", "3", r"\[gpis\] num_samples must be >= min_points = 10, got 3"),
])
def test_bad_overrides_are_refused_before_any_work(tmp_path, capsys, flag, value, match):
    out = tmp_path / "out"
    run_cli(capsys, ["sweep", "--hand", "dora", "--object", "sphere", flag, value, "--out", out], out, match=match)
    run_cli(capsys, ["tables", flag, value, "--out", out], out, match=match)


@pytest.mark.parametrize("flag,value,match", [
    ("--attempts", "0", r"\[grid\] attempts must be >= 1, got 0"),
    ("--retry", "first", r"\[grid\] retry must be 'auto', 'all' or 'failed', got 'first'"),
])
def test_bad_attempt_overrides_are_refused(tmp_path, capsys, flag, value, match):
    out = tmp_path / "out"
    run_cli(capsys, ["sweep", "--hand", "dora", "--object", "sphere", flag, value, "--out", out], out, match=match)


def test_a_bad_gpis_resolution_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    run_cli(capsys, ["gpis", "--object", "sphere", "--resolution", "1", "--out", out], out,
            match=r"--resolution 1 must be an integer in \[8, 512\]")


# ------------------------------------------------------------------------------------ outputs


def _commands(out: Path):
    """Every command that writes into ``out`` (a directory), at its cheapest."""
    return {
        "sweep": ["sweep", "--hand", "dora", "--object", "sphere", "--poses", "4", "--quiet", "--out", out],
        "gpis": ["gpis", "--object", "sphere", "--out", out],
        "tables": ["tables", "--poses", "4", "--quiet", "--out", out],
        "hands": ["hands", "show", "dora", "--out", out / "dora.png"],
        "render": ["render", "--in", out, "--index", "0", "--out", out / "grasp.png"],
    }


def test_an_out_under_a_file_is_refused_by_every_command(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("keep me")
    out = blocker / "out"
    for name, argv in _commands(out).items():
        if name == "render":
            continue  # --in would be refused first; render's --out is checked below
        run_cli(capsys, argv, None, match=r"a_file/out.*(is a file, not a directory|is not a directory)")
    assert blocker.read_text() == "keep me"


def test_an_out_without_write_permission_is_refused(tmp_path, capsys, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    # the process may run as root, which passes every permission test: refuse this directory by hand
    monkeypatch.setattr(os, "access", lambda path, mode: False if Path(path) == locked else real_access(path, mode))
    for name, argv in _commands(locked / "out").items():
        if name == "render":
            continue
        run_cli(capsys, argv, locked, match=r"locked/out: cannot write it inside .*locked \(no write permission\)")
    with pytest.raises(OutputError, match="no write permission"):
        from gpis_jax.files import check_writable

        check_writable(locked / "out", ["results.json"], force=False)


@pytest.mark.parametrize("command,names", [
    ("sweep", ["results.json"]), ("gpis", ["gpis.json"]), ("tables", ["tables.md"]), ("hands", ["dora.png"]),
])
def test_an_existing_result_is_not_overwritten_without_force(tmp_path, capsys, command, names):
    out = tmp_path / "out"
    out.mkdir()
    for name in names:
        (out / name).write_text("earlier result")
    run_cli(capsys, _commands(out)[command], None, match=r"(already holds|exists).*--force")
    assert sorted(p.name for p in out.iterdir()) == sorted(names)
    assert all((out / name).read_text() == "earlier result" for name in names)


# ------------------------------------------------------------------------------------ validate, render


@pytest.fixture()
def broken_sweep(tmp_path):
    folder = tmp_path / "sweep"
    folder.mkdir()
    (folder / "results.json").write_text("{ not json")
    (folder / "grasps.npz").write_bytes(b"PK\x03\x04 broken")
    return folder


@pytest.mark.parametrize("argv", [
    ["validate", "--in", "{missing}"], ["validate", "--in", "{empty}"], ["validate", "--in", "{broken}"],
    ["render", "--in", "{missing}", "--index", "0", "--out", "{png}"],
    ["render", "--in", "{empty}", "--best", "2", "--out", "{png}"],
    ["render", "--in", "{broken}", "--index", "0", "--out", "{png}"],
], ids=["validate-missing", "validate-empty", "validate-corrupt", "render-missing", "render-empty", "render-corrupt"])
def test_validate_and_render_refuse_what_is_not_a_sweep(tmp_path, capsys, broken_sweep, argv):
    empty = tmp_path / "empty"
    empty.mkdir()
    png_dir = tmp_path / "pictures"
    names = dict(missing=tmp_path / "nowhere", empty=empty, broken=broken_sweep, png=png_dir / "grasp.png")
    argv = [a.format(**names) for a in argv]
    before = sorted(p.name for p in broken_sweep.iterdir())
    run_cli(capsys, argv, png_dir, match=r"--in .*(nowhere|empty|sweep).*(not a sweep directory|cannot read|corrupt|"
                                         r"not valid|could not)")
    assert sorted(p.name for p in broken_sweep.iterdir()) == before  # no validation files next to it
    assert _nothing_in(empty)


# ------------------------------------------------------------------------------------ the Python API


def test_the_api_raises_named_errors_never_bare_ones(tmp_path):
    config = load_config(None)
    with pytest.raises(OptionError, match=r"method 'gradient' unknown; methods: attractor, baseline"):
        run_sweep("dora", "sphere", config, method="gradient", progress=False)
    with pytest.raises(HandSpecError):
        run_sweep("robotiq", "sphere", config, progress=False)
    with pytest.raises(MeshError):
        run_sweep("dora", "teapot", config, progress=False)
    with pytest.raises(HandSpecError, match="link_point_spacing must be > 0"):
        load_hand("dora", link_point_spacing=0.0)
    with pytest.raises(ConfigError, match="components must be one of"):
        fit_object("sphere", config.gpis.__class__(mesh_components="most"))
    with pytest.raises(ConfigError, match="object name"):
        fit_object("sphere", name="a/b")
    # every named error is a GraspInputError, which the CLI turns into exit 2
    for error in (PointCloudError, MeshError, HandSpecError, ConfigError, ResultExistsError, ValidationError,
                  OptionError, OutputError):
        assert issubclass(error, GraspInputError) and error.__module__ == errors.__name__
