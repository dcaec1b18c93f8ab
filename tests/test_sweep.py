"""Whole sweeps: every built-in hand and every paper object is NaN-free on the full grid (reduced step
cap), deterministic, and the CLI writes its files, refuses to overwrite, and fails cleanly on bad input."""

import dataclasses
import json
import os
import stat

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpis_jax import gpis as gp
from hands.kinematics import fingertip_frames
from hands.spec import builtin_hands
from planners.baseline import closing_directions
from planners.cli import main
from planners.config import Config, GridConfig, PlannerConfig
from planners.sweep import SWEEP_FILES, run_sweep, write_sweep

# One start per grid point here (400 rows, not 6,400): the default 16 attempts are tested on small grids.
FULL_GRID = Config(grid=GridConfig(attempts=1), planner=PlannerConfig(max_steps=25))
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
    assert np.all(np.isfinite(sweep.result.quality)) and np.all(sweep.result.quality[~sweep.result.on_surface] == 0)


# Each hand on the full 400-pose grid with one object, a different one per hand, so that every hand and
# each of the three paper objects run on the full grid (all nine pairs took 170 s of CI time).
FULL_GRID_PAIRS = [(hand, ("teacan", "mustard_bottle", "banana")[i % 3]) for i, hand in enumerate(builtin_hands())]


@pytest.mark.slow
@pytest.mark.parametrize("hand,obj", FULL_GRID_PAIRS)
def test_full_400_pose_sweep_is_finite(hand, obj):
    sweep = run_sweep(hand, obj, FULL_GRID, progress=False, chunk_steps=25)
    assert sweep.result.converged.shape == (400,)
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
    np.testing.assert_array_equal(first.result.quality, second.result.quality)
    assert first.result.converged.any()  # the run does plan something


def first_on_a_closing_path(q_finger, q_star, span, lower, upper, directions):
    """Brute force: the smallest ``t`` in [0, 1] and the direction ``k`` for which the baseline's path
    ``clip(q* + t d_k span)`` (one finger's joints) passes through ``q_finger``, and the residual (rad)."""
    t = np.linspace(0.0, 1.0, 2001)
    paths = np.clip(q_star + t[None, :, None] * directions[:, None, :] * span, lower, upper)  # (D, T, j)
    residual = np.max(np.abs(paths - q_finger), axis=-1)
    k, i = np.unravel_index(np.argmin(residual), residual.shape)
    first = int(np.argmax(residual[k] <= residual[k, i] + 1e-12))
    return int(k), float(t[first]), float(residual[k, i])


def test_baseline_contacts_are_first_surface_crossings_of_its_closing_paths():
    """Every contact the fixed-palm baseline (``[baseline] approach = "fixed"``, the paper's)
    reports is the fingertip (FK of the returned q, palm unmoved) at the first surface crossing of
    one of its closing paths, with the normal error it reports; a finger without one reports 180 deg;
    converged means all fingers within ``normal_tol_deg``. (The approach search: tests/test_baseline.py.)

    (On this grid the fixed palm grasps nothing, even at 60 deg: the two opposing fingers cannot reach
    the 4 cm sphere from the initial palm poses. The per-finger contacts are what it computes.)"""
    config = Config(grid=GridConfig(num_azimuth=4, num_polar=4, up="polar", attempts=1))  # the paper's grid, one start each
    config = config.replace(baseline=dataclasses.replace(config.baseline, approach="fixed", num_directions=64,
                                                         closing_steps=20))
    sweep = run_sweep("dora", "sphere", config, method="baseline", progress=False)
    assert sweep.summary["method"] == "baseline"
    assert_finite(sweep)
    hand, result, model = sweep.hand, sweep.result, sweep.gpis
    np.testing.assert_array_equal(result.palm_pos, sweep.grid.palm_pos.astype(result.palm_pos.dtype))
    np.testing.assert_array_equal(result.palm_rot, sweep.grid.palm_rot.astype(result.palm_rot.dtype))
    lower, upper, q_star = (np.asarray(a, np.float64) for a in (hand.q_lower, hand.q_upper, hand.q_star))
    assert np.all(result.q >= lower - 1e-6) and np.all(result.q <= upper + 1e-6)
    error = result.normal_error_deg
    np.testing.assert_array_equal(
        result.converged, np.all(error < config.planner.normal_tol_deg, axis=1) & result.within_limits)

    frames = jax.jit(jax.vmap(lambda p, r, q: fingertip_frames(hand, p, r, q)))
    tips, tip_normals = (np.asarray(a, np.float64) for a in frames(result.palm_pos, result.palm_rot, result.q))
    np.testing.assert_allclose(result.attractors, tips, atol=1e-5)  # the baseline's contacts
    np.testing.assert_allclose(result.contact_points, tips, atol=1e-5)
    found = error < 180.0
    np.testing.assert_array_equal(error[~found], 180.0)
    assert found.any(axis=1).mean() >= 0.75  # contacts exist: the checks below are not vacuous
    surface = jax.jit(jax.vmap(jax.vmap(lambda p: (gp.signed_distance(model, p), gp.surface(model, p)[1]))))
    distance, surface_normals = (np.asarray(a, np.float64) for a in surface(jnp.asarray(tips, model.centre.dtype)))
    assert np.all(np.abs(distance[found]) < 2e-4)  # on the GPIS zero level (bisection-refined)
    cosine = np.clip(np.sum(tip_normals * -surface_normals, axis=-1), -1.0, 1.0)
    np.testing.assert_allclose(error[found], np.degrees(np.arccos(cosine))[found], atol=0.05)

    # each found contact lies on a closing path, and the fingertip is outside before it on that path
    directions = closing_directions(hand.dof, config.baseline)
    span = upper - lower
    ts = np.linspace(0.0, 1.0, config.baseline.closing_steps)
    value_at = jax.jit(jax.vmap(lambda p, r, q: jax.vmap(lambda x: gp.value(model, x))(fingertip_frames(hand, p, r, q)[0]),
                                in_axes=(None, None, 0)))
    finger_of_joint = np.asarray(hand.finger_of_joint)
    for pose, finger in zip(*np.nonzero(found)):
        joints = finger_of_joint == finger
        k, t, residual = first_on_a_closing_path(np.asarray(result.q[pose], np.float64)[joints], q_star[joints],
                                                 span[joints], lower[joints], upper[joints], directions[:, joints])
        assert residual < 1e-3, f"pose {pose} finger {finger}: q is on no closing path"
        earlier = ts[ts < t - 1e-3]
        path = np.clip(q_star + earlier[:, None] * directions[k] * span, lower, upper)
        values = np.asarray(value_at(result.palm_pos[pose], result.palm_rot[pose], jnp.asarray(path, result.q.dtype)))
        assert np.all(values[:, finger] > 0), f"pose {pose} finger {finger}: not the first crossing"


def test_write_sweep_files_and_refuse_overwrite(tmp_path, small_sweep):
    sweep = small_sweep
    write_sweep(sweep, tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(SWEEP_FILES)
    summary = json.loads((tmp_path / "out" / "results.json").read_text())
    assert summary["poses"] == 9 and summary["config"]["planner"]["max_steps"] == 60
    arrays = np.load(tmp_path / "out" / "grasps.npz")
    assert arrays["q"].shape == (9, 8) and arrays["contact_points"].shape == (9, 3, 3)
    umask = os.umask(0o022)  # the files respect the umask (readable by others at 022), not mkstemp's 0600
    try:
        write_sweep(sweep, tmp_path / "modes")
    finally:
        os.umask(umask)
    for path in (tmp_path / "modes").iterdir():
        assert stat.S_IMODE(path.stat().st_mode) == 0o644, path
    from gpis_jax.errors import ResultExistsError

    with pytest.raises(ResultExistsError, match="--force"):
        write_sweep(sweep, tmp_path / "out")
    write_sweep(sweep, tmp_path / "out", force=True)


def test_cli_sweep_writes_three_files(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["sweep", "--hand", "dora", "--object", "sphere", "--poses", "9", "--max-steps", "60", "--quiet", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(SWEEP_FILES)
    rows = json.loads((out / "results.json").read_text())["timing"]["rows_planned"]  # on a CPU: retry "failed"
    assert f"dora x sphere (attractor, 9 poses, up to {Config().grid.attempts} starts each, {rows} planned)" in capsys.readouterr().out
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
