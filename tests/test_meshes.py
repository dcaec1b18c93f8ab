"""Scan-like meshes and raw clouds (issue 12): cleaning, outward normals on concave and thin-walled
shapes, names from dataset layouts, and the fidelity guard. The shapes are generated in code
(gpis_jax.procedural); no third-party scan is used."""

import dataclasses
import json
import warnings

import igl
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from gpis_jax import gpis as gp
from gpis_jax import procedural
from gpis_jax.errors import ConfigError, MeshError
from gpis_jax.fidelity import fidelity_guard, suggested_samples
from gpis_jax.mesh_cleaning import clean_mesh
from gpis_jax.mesh_distance import MeshDistance
from gpis_jax.objects import dense_samples, load_object, object_name, sample_surface
from gpis_jax.orientation import orient_mesh
from gpis_jax.pipeline import fit_object
from gpis_jax.samples import estimate_normals
from planners.cli import main
from planners.config import load_config


@pytest.fixture(scope="module")
def shapes():
    return {name: procedural.procedural_shape(name) for name in procedural.PROCEDURAL_SHAPES}


@pytest.fixture(scope="module")
def files(tmp_path_factory, shapes):
    """Each shape as dataset-style files: <variant>/<shape>_scan/google_16k/nontextured.stl (and mm/<shape>_scan/model.stl)."""
    root = tmp_path_factory.mktemp("scans")
    rng = np.random.default_rng(0)
    out = {}
    for name, shape in shapes.items():
        faces = np.asarray(shape.mesh.faces).copy()
        flip = rng.random(len(faces)) < 0.3
        faces[flip] = faces[flip][:, ::-1]
        variants = {
            "clean": shape.mesh,
            "slivers": procedural.add_sliver_pairs(shape.mesh, count=24, seed=1),
            "flipped": trimesh.Trimesh(shape.mesh.vertices, faces, process=False),
            "offset": procedural.off_centre(procedural.add_sliver_pairs(shape.mesh, count=24, seed=1)),
        }
        for variant, mesh in variants.items():
            path = root / variant / f"{name}_scan" / "google_16k" / "nontextured.stl"
            path.parent.mkdir(parents=True)
            mesh.export(path)
            out[name, variant] = path
        path = root / "mm" / f"{name}_scan" / "model.stl"
        path.parent.mkdir(parents=True)
        procedural.export_millimetres(shape.mesh, path)
        out[name, "mm"] = path
    return out


def _load_quietly(path, **kwargs):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        source = load_object(str(path), **kwargs)
    return source, [str(w.message) for w in caught]


def _sdf_agreement(shape, samples, offset=np.zeros(3)):
    """cos of the angle between each sample normal and the SDF's outward normal (the material's)."""
    truth = procedural.sdf_normals(shape.sdf, samples.points - offset)
    return np.einsum("ij,ij->i", samples.normals, truth)


# ------------------------------------------------------------------------------ procedural shapes


def test_procedural_shapes_are_closed_thin_walled_scans(shapes):
    bowl, mug = shapes["bowl"], shapes["mug"]
    for shape in (bowl, mug):
        assert shape.mesh.is_watertight and shape.mesh.is_winding_consistent and shape.mesh.volume > 0
        assert shape.thickness == pytest.approx(0.004)
        vertices = np.asarray(shape.mesh.vertices)
        assert np.abs(shape.sdf(vertices)).max() < 1e-3  # the mesh lies on the SDF's zero level
    np.testing.assert_allclose(bowl.mesh.extents, [0.16, 0.16, 0.055], atol=3e-3)
    assert mug.mesh.extents[0] > 0.12  # the handle sticks out
    assert mug.mesh.euler_number == 0  # one closed surface of genus 1: the hole of the handle
    # the hazard is real: a plain trimesh load of the sliver file is not watertight, with no open edge
    slivers = procedural.add_sliver_pairs(bowl.mesh, count=24, seed=1)
    merged = trimesh.Trimesh(slivers.vertices, slivers.faces, process=True)
    assert not merged.is_watertight
    assert len(trimesh.grouping.group_rows(merged.edges_sorted, require_count=1)) == 0
    with pytest.raises(ConfigError, match="voxel"):
        procedural.thin_bowl(voxel=0.003)  # coarser than half the wall


# ------------------------------------------------------------------------------ cleaning and orientation


@pytest.mark.parametrize("name", procedural.PROCEDURAL_SHAPES)
def test_slivers_give_the_same_mesh_and_normals_as_the_clean_mesh(files, name):
    clean, clean_warnings = _load_quietly(files[name, "clean"])
    slivers, sliver_warnings = _load_quietly(files[name, "slivers"])
    assert not clean_warnings
    assert len(sliver_warnings) == 1 and "removed 48 sliver faces" in sliver_warnings[0]
    assert "[loader path: closed]" in sliver_warnings[0]
    assert clean.loader_path == slivers.loader_path == "closed"
    assert slivers.loader_report["cleaning"]["sliver_faces"] == 48
    np.testing.assert_array_equal(slivers.mesh.faces, clean.mesh.faces)
    np.testing.assert_array_equal(slivers.mesh.vertices, clean.mesh.vertices)
    for a, b in ((sample_surface(clean, 60), sample_surface(slivers, 60)), (dense_samples(clean, 500), dense_samples(slivers, 500))):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.normals, b.normals)


@pytest.mark.parametrize("name", procedural.PROCEDURAL_SHAPES)
def test_bowl_and_mug_normals_point_out_of_the_material(files, shapes, name):
    shape = shapes[name]
    source, _ = _load_quietly(files[name, "slivers"])
    held_out = dense_samples(source, 3000)
    cos = _sdf_agreement(shape, held_out)
    assert cos.min() > 0.0 and np.mean(cos > 0.9) > 0.99
    # inner surfaces (the cavity side of the wall) point into the cavity, i.e. out of the material:
    points, normals = held_out.points, held_out.normals
    if name == "bowl":
        centre = np.array([0.0, 0.0, 0.5 * (0.08**2 + 0.055**2) / 0.055])
        inner = np.linalg.norm(points - centre, axis=1) < np.linalg.norm(centre) - 0.5 * shape.thickness
        toward_cavity = centre - points
    else:
        rho = np.linalg.norm(points[:, :2], axis=1)
        inner = (rho < 0.04 - 0.5 * shape.thickness) & (points[:, 2] > 0.012) & (points[:, 2] < 0.09)
        toward_cavity = -np.concatenate([points[:, :2], np.zeros((len(points), 1))], axis=1)
    assert inner.sum() > 300
    assert np.all(np.einsum("ij,ij->i", normals[inner], toward_cavity[inner]) > 0)
    # and stepping 1 mm (a quarter of the wall) along the normal leaves the material, against it enters
    w_out = igl.winding_number(source.mesh.vertices, source.mesh.faces.astype(np.int64), points[:500] + 1e-3 * normals[:500])
    w_in = igl.winding_number(source.mesh.vertices, source.mesh.faces.astype(np.int64), points[:500] - 1e-3 * normals[:500])
    assert np.all(w_out < 0.1) and np.all(w_in > 0.9)


def test_inconsistent_winding_is_oriented_by_visibility(files, shapes):
    source, caught = _load_quietly(files["mug", "flipped"])
    assert source.loader_path == "visibility"
    assert len(caught) == 1 and "visible from outside" in caught[0] and "[loader path: visibility]" in caught[0]
    assert _sdf_agreement(shapes["mug"], dense_samples(source, 2000)).min() > 0.0


def test_open_consistent_mesh_uses_its_own_winding_capped(shapes):
    mesh = shapes["bowl"].mesh
    centre = mesh.triangles_center
    hole = (centre[:, 2] < 0.004) & (np.linalg.norm(centre[:, :2], axis=1) < 0.02)  # the outer bottom
    inverted = trimesh.Trimesh(mesh.vertices, np.asarray(mesh.faces)[~hole][:, ::-1], process=False)
    oriented, report = orient_mesh(procedural.off_centre(inverted))  # plain signed volume would depend on the origin
    assert report.path == "open" and report.open_edges > 0 and report.flipped_faces == len(inverted.faces)
    assert "not watertight" in report.describe()
    cos = np.einsum("ij,ij->i", oriented.face_normals,
                    procedural.sdf_normals(shapes["bowl"].sdf, oriented.triangles_center - np.array([0.35, -0.2, 0.5])))
    assert np.all(cos > 0)


def test_cavity_shell_stays_inward_and_a_wrong_piece_is_flipped():
    outer = trimesh.creation.icosphere(subdivisions=2, radius=0.04)
    inner = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    for inner_faces, flips in ((inner.faces[:, ::-1], 0), (inner.faces, len(inner.faces))):
        hollow = trimesh.Trimesh(np.concatenate([outer.vertices, inner.vertices]),
                                 np.concatenate([outer.faces, inner_faces + len(outer.vertices)]), process=False)
        oriented, report = orient_mesh(hollow)
        assert report.path == "closed" and report.pieces == 2 and report.flipped_faces == flips
        radial = np.einsum("ij,ij->i", oriented.face_normals, oriented.triangles_center)
        assert np.all(radial[: len(outer.faces)] > 0) and np.all(radial[len(outer.faces):] < 0)  # cavity wall inward


def test_cleaning_drops_debris_degenerate_faces_and_keeps_the_largest_on_request():
    box = trimesh.creation.box(extents=(0.05, 0.04, 0.03))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    far = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    flat = np.array([[0.1, 0, 0], [0.11, 0, 0], [0.1, 0.01, 0]])  # a double-sided flat triangle: zero volume
    vertices = np.concatenate([v, far.vertices + [0.2, 0, 0], flat, v[f[0, :1]]])  # vertex 19: a copy
    faces = np.concatenate([f, far.faces + 8, [[16, 17, 18], [16, 18, 17]], [[0, 1, 1]], [[19, *f[0, 1:]]]])
    cleaned, report = clean_mesh(trimesh.Trimesh(vertices, faces, process=False))
    # the copy of vertex 0 merges; the repeated-index face is degenerate; the flat pair cancels as slivers
    assert report.merged_vertices == 1 and report.degenerate_faces == 1 and report.sliver_faces == 2
    assert report.duplicate_faces == 1  # the face on vertex 19 became a second copy of box face 0
    assert report.components == 2 and len(cleaned.faces) == 24 and cleaned.is_watertight
    largest, report = clean_mesh(trimesh.Trimesh(vertices, faces, process=False), components="largest")
    assert report.other_components == 1 and len(largest.faces) == 12
    np.testing.assert_allclose(largest.extents, [0.05, 0.04, 0.03])
    with pytest.raises(ConfigError, match="components"):
        clean_mesh(box, components="biggest")
    with pytest.raises(MeshError, match="no faces of positive area remain"):
        clean_mesh(trimesh.Trimesh(flat, [[0, 1, 2], [0, 2, 1]], process=False))


def test_all_degenerate_mesh_file_is_an_error_with_exit_2(tmp_path, capsys):
    path = tmp_path / "needles.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n")
    with pytest.raises(MeshError, match="positive area"):
        load_object(str(path))
    assert main(["gpis", "--object", str(path), "--out", str(tmp_path / "g")]) == 2
    assert "error:" in capsys.readouterr().err


# ------------------------------------------------------------------------------ units, origin


def test_off_centre_and_millimetre_files_give_the_clean_surface(files, shapes):
    clean, _ = _load_quietly(files["bowl", "clean"])
    moved, caught = _load_quietly(files["bowl", "offset"])
    assert moved.loader_path == "closed" and "removed 48 sliver faces" in caught[0]
    shift = np.array([0.35, -0.2, 0.5])
    assert len(moved.mesh.faces) == len(clean.mesh.faces)
    np.testing.assert_allclose(np.sort(moved.mesh.vertices, axis=0), np.sort(clean.mesh.vertices, axis=0) + shift,
                               atol=1e-7)  # the same vertices (STL stores float32), maybe in another order
    assert _sdf_agreement(shapes["bowl"], dense_samples(moved, 1000), offset=shift).min() > 0
    with pytest.warns(UserWarning, match="millimetres"):
        load_object(str(files["bowl", "mm"]))
    metres, caught = _load_quietly(files["bowl", "mm"], scale=0.001)
    assert not caught and metres.loader_path == "closed" and metres.name == "bowl_scan"
    np.testing.assert_allclose(metres.mesh.bounds, clean.mesh.bounds, atol=1e-6)


# ------------------------------------------------------------------------------ raw clouds


def test_bowl_cloud_without_normals_is_oriented_out_of_the_material(tmp_path):
    bowl = procedural.thin_bowl(voxel=0.003, thickness=0.006)
    points = np.asarray(trimesh.sample.sample_surface(bowl.mesh, 8000, seed=2)[0])
    truth = procedural.sdf_normals(bowl.sdf, points)
    normals = estimate_normals(points)
    cos = np.einsum("ij,ij->i", normals, truth)
    assert np.mean(cos > 0) > 0.995
    # the inner surface (about half the points, none on the convex hull) points into the cavity
    inner = truth[:, 2] > 0.3  # the inner wall's outward normal points up into the bowl
    assert inner.mean() > 0.35 and np.mean(cos[inner] > 0) > 0.995
    np.save(tmp_path / "bowl_cloud.npy", points)
    source = load_object(str(tmp_path / "bowl_cloud.npy"))
    assert source.loader_path == "cloud-estimated" and source.normals_estimated and source.name == "bowl_cloud"


# ------------------------------------------------------------------------------ names


@pytest.mark.parametrize("path, expected", [
    ("ycb/025_mug/google_16k/textured.obj", "025_mug"),
    ("ycb/024_bowl/tsdf/nontextured.stl", "024_bowl"),
    ("shapenet/1a2b3c/models/model_normalized.obj", "1a2b3c"),
    ("scans/teapot/MESH.PLY", "teapot"),
    ("scans/teapot/teapot_v2.obj", "teapot_v2"),
    ("model/mesh/model.obj", None),  # every folder generic: the stem (but absolute parents may name it)
    ("teacan", "teacan"),
    ("025_mug.v2", "025_mug.v2"),  # a name stays itself (the tables name runs by it)
])
def test_generic_file_stems_take_the_folder_name(tmp_path, monkeypatch, path, expected):
    monkeypatch.chdir(tmp_path)
    name = object_name(path)
    assert name == (tmp_path.name if expected is None else expected)


def test_name_override_in_the_python_api_and_generic_names_on_load(files):
    source, _ = _load_quietly(files["bowl", "clean"])
    assert source.name == "bowl_scan"  # .../bowl_scan/google_16k/nontextured.stl: the nearest non-generic folder
    named, _ = _load_quietly(files["bowl", "clean"], name="cereal bowl")
    assert named.name == "cereal bowl"
    assert load_object("sphere", name="ball").name == "ball"
    assert fit_object("sphere", gp.GPISConfig(num_samples=20, min_points=10), name="ball").source.name == "ball"
    for bad in ("", "   ", "a/b", "..", 3):
        with pytest.raises(ConfigError, match="object name"):
            load_object("sphere", name=bad)


# ------------------------------------------------------------------------------ fidelity guard


def test_fidelity_guard_warns_on_a_poor_fit_and_passes_a_good_one(files):
    config = gp.GPISConfig()
    fitted = fit_object(str(files["bowl", "clean"]), config)
    with pytest.warns(UserWarning, match=r"fits its object poorly.*mean normal error .* deg > 15 deg.*--samples 150 \(now 60"
                                         r".*sampling = \"residual\".*--config thin_walls"):
        check = fidelity_guard(fitted.model, fitted.source, config)
    assert not check["within_thresholds"] and check["suggested_samples"] == suggested_samples(60) == 150
    assert check["normal_error_deg_mean"] > 15 and check["loader_path"] == "closed" and check["held_out_points"] == 2000
    assert check["thresholds"] == {"normal_error_deg_mean": 15.0, "distance_mm_mean": 2.0, "phantom_area_share": 0.01}
    good = fit_object("sphere", config)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check = fidelity_guard(good.model, good.source, config)
    assert check["within_thresholds"] and check["warning"] is None and check["suggested_samples"] is None
    strict = gp.GPISConfig(fidelity_distance_m=1e-6)
    with pytest.warns(UserWarning, match=r"mean distance .* mm > 0.001 mm"):
        assert not fidelity_guard(good.model, good.source, strict)["within_thresholds"]


def test_fidelity_guard_sees_zero_level_surface_off_the_object():
    """Held-out surface samples cannot see a sheet of zero level away from the object; the phantom
    check can. The banana's 60-sample GPIS with the interior sample at the deepest point by the
    samples (the cloud-based rule) grows one on the concave side, centimetres off the mesh; with the
    interior sample placed by the mesh (``interior = "medial"``) it has none."""
    deepest = gp.GPISConfig(interior="deepest")
    fitted = fit_object("banana", deepest)
    with pytest.warns(UserWarning, match=r"% of its zero level lies more than 5 mm off the real surface.*interior = \"medial\""):
        check = fidelity_guard(fitted.model, fitted.source, deepest)
    assert check["phantom_area_share"] > 0.05 and check["phantom_distance_mm_max"] > 20 and not check["within_thresholds"]
    medial = gp.GPISConfig(interior="medial")
    fitted = fit_object("banana", medial)
    check = fidelity_guard(fitted.model, fitted.source, medial, warn=False)
    assert check["phantom_area_share"] < 0.01 and check["phantom_distance_mm_max"] < 5 and check["within_thresholds"]


def test_thin_bowl_fits_within_10_deg_at_150_samples_with_its_interior_sample_in_the_wall(files):
    """Issue 12's target on the thin bowl with ``--config thin_walls`` (150 samples, ``[gpis] interior =
    "medial"``, ``sample_normal_weight = 0.1``, ``normal_targets = "thickness"``): mean normal error at
    held-out samples <= 10 deg; the interior sample (Eq. 11) lies inside the wall (the mesh's exact
    test), at the rounded depth of the thickness targets, -rounded_depth(depth, delta) / p_max; the
    paper's rule (the centre, in the bowl's cavity, at l = -1) fits worse."""
    config = load_config("thin_walls").gpis
    fitted = fit_object(str(files["bowl", "clean"]), config)
    check = fidelity_guard(fitted.model, fitted.source, config, warn=False)
    assert check["normal_error_deg_mean"] <= 10.0, check
    mesh = MeshDistance(fitted.source.mesh)
    interior = np.asarray(fitted.model.interior, float)
    depth = -float(mesh(interior[None])[0])
    assert depth > 0
    spacing = gp.sample_spacing(fitted.samples.points, fitted.samples.normals)
    target = -float(gp.rounded_depth(depth, spacing)) / float(fitted.model.scale)
    assert spacing > 2 * depth  # a wall far thinner than the sample spacing: its parabola, not -depth
    x = (interior - np.asarray(fitted.model.centre)) / float(fitted.model.scale)
    assert float(gp.mean_normalized(fitted.model, jnp.asarray(x))[0]) == pytest.approx(target, abs=2e-3)
    paper = dataclasses.replace(config, interior="centre")
    paper_fit = fit_object(str(files["bowl", "clean"]), paper)
    assert mesh(np.asarray(paper_fit.model.interior, float)[None])[0] > 0  # the centre is outside the bowl
    assert fidelity_guard(paper_fit.model, paper_fit.source, paper, warn=False)["normal_error_deg_mean"] > check["normal_error_deg_mean"] + 2


def test_mug_fits_within_10_deg_at_150_samples_with_thickness_normal_targets(files):
    """Issue 12's target on the mug with ``--config thin_walls``: mean normal error at held-out samples
    <= 10 deg, clean and moved off the origin (another draw of the samples), with 150 samples; the
    paper's unit normal targets (Eq. 10) with the same samples miss it: its 4 mm walls are far thinner
    than the samples' spacing on a face, so their normal targets are scaled down (a parabola across
    the wall, ``gpis_jax.gpis.normal_scales``) while the solid handle keeps more."""
    config = load_config("thin_walls").gpis
    assert config.normal_targets == "thickness" and config.num_samples == 150
    fits = {variant: fit_object(str(files["mug", variant]), config) for variant in ("clean", "offset")}
    for variant, fitted in fits.items():
        check = fidelity_guard(fitted.model, fitted.source, config, warn=False)
        assert check["normal_error_deg_mean"] <= 10.0 and check["distance_mm_mean"] < 1.0, (variant, check)
        assert (fitted.report.num_surface, fitted.report.num_training) == (150, 165)
    unit = dataclasses.replace(config, normal_targets="unit")
    plain = fit_object(str(files["mug", "clean"]), unit)
    np.testing.assert_array_equal(plain.samples.points, fits["clean"].samples.points)
    assert fidelity_guard(plain.model, plain.source, unit, warn=False)["normal_error_deg_mean"] > 10.0
    points, normals = fits["clean"].samples
    spacing = gp.sample_spacing(points, normals)
    scales = gp.normal_scales(points, normals, float(fits["clean"].model.scale), spacing, MeshDistance(fits["clean"].source.mesh))
    handle = points[:, 0] > 0.05  # the handle's tube (5.5 mm radius) beyond the wall
    assert 0.01 < spacing < 0.03 and np.median(scales[~handle]) < 0.15 < np.median(scales[handle]) <= 1.0


def test_fidelity_guard_is_written_into_results_json(files, tmp_path):
    # the same grid and step cap as tests/test_sweep.py's small sweep: one planner compilation; one attempt
    # (the guard is under test, and on the bowl every one of 16 attempts would plan)
    out = tmp_path / "sweep"
    argv = ["sweep", "--hand", "dora", "--object", str(files["bowl", "clean"]), "--poses", "9", "--max-steps", "60",
            "--attempts", "1", "--quiet", "--out", str(out)]
    with pytest.warns(UserWarning, match="--samples 150"):
        assert main(argv) == 0
    summary = json.loads((out / "results.json").read_text())
    block = summary["gpis_fidelity"]
    assert summary["object"]["name"] == "bowl_scan"
    assert block["within_thresholds"] is False and block["suggested_samples"] == 150
    assert block["loader_path"] == "closed" and block["normal_error_deg_mean"] > 15.0
    assert "--samples 150" in block["warning"]


def test_gpis_command_takes_samples_and_name(tmp_path):
    out = tmp_path / "g"
    assert main(["gpis", "--object", "sphere", "--samples", "30", "--name", "ball", "--resolution", "20", "--out", str(out)]) == 0
    report = json.loads((out / "gpis.json").read_text())
    assert report["object"] == "ball" and report["config"]["num_samples"] == 30 and report["fit"]["num_surface"] == 30
    assert report["fidelity"]["within_thresholds"] is True and report["loader"]["path"] == "builtin"
