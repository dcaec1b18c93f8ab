"""Whole sweeps: every built-in hand x object is NaN-free (reduced step cap), deterministic, and the
CLI writes its files, refuses to overwrite, and fails cleanly on bad input."""

import dataclasses
import json

import numpy as np
import pytest

from gpis_jax.objects import BUILTIN_OBJECTS
from hands.spec import builtin_hands
from planners.cli import main
from planners.config import Config, GridConfig, PlannerConfig
from planners.sweep import SWEEP_FILES, run_sweep, write_sweep

FULL_GRID = Config(planner=PlannerConfig(max_steps=25, chunk_steps=25))
# One small config for the other tests, so that they share one compilation (the CLI test too:
# --poses 9 --max-steps 60 gives the same config).
SMALL = Config(grid=GridConfig(num_azimuth=3, num_polar=3), planner=PlannerConfig(max_steps=60))


@pytest.fixture(scope="module")
def small_sweep():
    return run_sweep("dora", "sphere", SMALL, progress=False)


def assert_finite(sweep):
    for name, value in sweep.result._asdict().items():
        value = np.asarray(value)
        if value.dtype.kind == "f":
            assert np.all(np.isfinite(value)), f"{name} has NaN/inf"
    assert np.all(np.isfinite(sweep.quality))


@pytest.mark.slow
@pytest.mark.parametrize("hand", builtin_hands())
def test_full_400_pose_sweep_every_object_is_finite(hand):
    for obj in BUILTIN_OBJECTS:
        sweep = run_sweep(hand, obj, FULL_GRID, progress=False)
        assert sweep.result.success.shape == (400,)
        assert_finite(sweep)
        lower, upper = np.asarray(sweep.hand.q_lower), np.asarray(sweep.hand.q_upper)
        assert np.all(sweep.result.q >= lower - 1e-6) and np.all(sweep.result.q <= upper + 1e-6)
        rot = sweep.result.palm_rot
        np.testing.assert_allclose(np.einsum("bji,bjk->bik", rot, rot), np.broadcast_to(np.eye(3), rot.shape), atol=1e-4)


def test_same_result_twice(small_sweep):
    first = small_sweep
    second = run_sweep("dora", "sphere", SMALL, progress=False)
    for a, b in zip(first.result, second.result):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(first.quality, second.quality)
    assert first.result.success.any()  # the run does plan something


def test_baseline_sweep_runs_and_is_finite():
    config = Config(grid=GridConfig(num_azimuth=4, num_polar=4))
    config = config.replace(baseline=dataclasses.replace(config.baseline, num_directions=16, closing_steps=20))
    sweep = run_sweep("dora", "sphere", config, method="baseline", progress=False)
    assert sweep.summary["method"] == "baseline"
    assert_finite(sweep)
    success = sweep.result.success
    assert np.all(sweep.result.normal_error_deg[success] < config.planner.normal_tol_deg)


def test_write_sweep_files_and_refuse_overwrite(tmp_path, small_sweep):
    sweep = small_sweep
    write_sweep(sweep, tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(SWEEP_FILES)
    summary = json.loads((tmp_path / "out" / "results.json").read_text())
    assert summary["poses"] == 9 and summary["config"]["planner"]["max_steps"] == 60
    arrays = np.load(tmp_path / "out" / "grasps.npz")
    assert arrays["q"].shape == (9, 8) and arrays["contact_points"].shape == (9, 3, 3)
    from gpis_jax.errors import ResultExistsError

    with pytest.raises(ResultExistsError, match="--force"):
        write_sweep(sweep, tmp_path / "out")
    write_sweep(sweep, tmp_path / "out", force=True)


def test_cli_sweep_writes_three_files(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["sweep", "--hand", "dora", "--object", "sphere", "--poses", "9", "--max-steps", "60", "--quiet", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(SWEEP_FILES)
    assert "success" in capsys.readouterr().out
    assert main(["sweep", "--hand", "dora", "--object", "sphere", "--poses", "4", "--quiet", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--hand", "nohand", "--object", "sphere"], "built-in hands"),
    (["--hand", "dora", "--object", "noobject"], "built-in"),
    (["--hand", "dora", "--object", "sphere", "--poses", "7"], "perfect square"),
])
def test_cli_bad_arguments_fail_cleanly(tmp_path, capsys, argv, message):
    out = tmp_path / "bad"
    assert main(["sweep", *argv, "--quiet", "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cli_bad_config_and_broken_mesh(tmp_path, capsys):
    config = tmp_path / "c.toml"
    config.write_text("[planner]\nalpah = 1.0\n")
    assert main(["sweep", "--hand", "dora", "--object", "sphere", "--config", str(config), "--out", str(tmp_path / "o")]) == 2
    assert "alpah" in capsys.readouterr().err
    mesh = tmp_path / "broken.obj"
    mesh.write_text("this is not an obj file\n")
    assert main(["sweep", "--hand", "dora", "--object", str(mesh), "--out", str(tmp_path / "o2")]) == 2
    assert "broken.obj" in capsys.readouterr().err
    assert not (tmp_path / "o").exists() and not (tmp_path / "o2").exists()


def test_cli_gpis_writes_three_files(tmp_path):
    out = tmp_path / "g"
    assert main(["gpis", "--object", "banana", "--resolution", "24", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["gpis.json", "gpis.png", "zero_level.ply"]
    report = json.loads((out / "gpis.json").read_text())
    assert report["fit"]["num_training"] == 75 and report["fidelity"]["held_out_points"] == 2000
