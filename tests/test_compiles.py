"""Compilation: gains are traced (no recompile for other values), compaction and the give-up rule.

Compilations are counted with JAX's monitoring events (one ``backend_compile`` event per XLA
compilation, eager op-by-op ones included), so a test fails if anything at all compiles anew.
"""

import dataclasses

import jax
import numpy as np
import pytest

from planners import planner as pl
from planners.config import SWITCHED_TERMS, PlannerConfig, QualityConfig, planner_config_leaves
from planners.quality import _epsilon_batch, epsilon_batch

from made_problems import dora_sphere



CONFIG = PlannerConfig(max_steps=60)
OTHER_GAINS = dict(alpha=0.45, beta=0.07, k_tan=0.4, k_nml=0.6, collision_gain=0.6, normal_tol_deg=12.0,
                   position_tol=0.0025, max_joint_step=0.04, opposition_gain=0.8, k_follow=0.07)


@pytest.fixture(scope="module")
def sphere():
    return dora_sphere(4)


def test_config_pytree_splits_gains_from_static_options():
    leaves, (static, switches) = planner_config_leaves(CONFIG)
    assert all(isinstance(x, float) for x in leaves) and len(leaves) > 20
    assert CONFIG.max_steps in static and CONFIG.jacobian in static and CONFIG.attractor_init in static
    assert switches == (True,) * len(SWITCHED_TERMS)
    off = dataclasses.replace(CONFIG, collision_gain=0.0)
    assert jax.tree_util.tree_structure(off) != jax.tree_util.tree_structure(CONFIG)  # a code path: static
    assert jax.tree_util.tree_structure(dataclasses.replace(CONFIG, beta=0.3)) == jax.tree_util.tree_structure(CONFIG)
    rebuilt = jax.tree_util.tree_map(lambda x: x, CONFIG)
    assert rebuilt == CONFIG and rebuilt.enabled("opposition_gain") and not off.enabled("collision_gain")

    @jax.jit
    def switched(config):  # inside jit the gains are tracers, the switches still Python bools
        assert isinstance(config.enabled("collision_gain"), bool)
        return config.beta * 2.0

    assert float(switched(CONFIG)) == pytest.approx(2 * CONFIG.beta)


def test_other_gains_reuse_the_compiled_plan(sphere, compiles_during):
    problem, grid = sphere
    poses = (grid.palm_pos[:4], grid.palm_rot[:4])
    (first, _), _ = compiles_during(pl.plan, problem, *poses, CONFIG, chunk_steps=20)
    other = dataclasses.replace(CONFIG, **OTHER_GAINS)
    (second, timing), count = compiles_during(pl.plan, problem, *poses, other, chunk_steps=20)
    assert count == 0 and timing["compiles"] == 0 and timing["compile_s"] == 0.0
    assert not np.allclose(np.asarray(first.q), np.asarray(second.q))  # the new gains did act
    # and a traced step with the other gains equals the step with them as constants
    reference = jax.jit(lambda s: jax.vmap(lambda x: pl.plan_step(x, problem, other)[0])(s))
    states = pl.initial_states(problem, *poses, other)
    for _ in range(other.max_steps):
        states = reference(states)
    # float64, 60 steps: rounding differences (traced vs folded constants) grow along the trajectory
    # (about 5e-9 here); a gain that did not act would differ by ~1e-3
    for a, b in zip(jax.tree_util.tree_leaves(second), jax.tree_util.tree_leaves(states)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-7, atol=1e-7)


def test_traced_config_plan_equals_python_loop_of_plan_step_with_the_plain_config(sphere):
    """float64: ``plan`` (config traced, AOT-compiled loop) vs ``plan_step`` looped in Python with the
    config's numbers as compile-time constants: the same trajectory up to float rounding."""
    problem, grid = sphere
    poses = (grid.palm_pos[4:8], grid.palm_rot[4:8])
    # 30 steps: further on, a flip of a discrete worst-point pick (below) can move a pose by ~1e-4
    config = dataclasses.replace(CONFIG, max_steps=30)
    planned, _ = pl.plan(problem, *poses, config, chunk_steps=15, compact=False)
    step = jax.jit(lambda s: jax.vmap(lambda x: pl.plan_step(x, problem, config)[0])(s))
    states = pl.initial_states(problem, *poses, config)
    for _ in range(config.max_steps):
        states = step(states)
    np.testing.assert_array_equal(np.asarray(planned.reason), np.asarray(states.reason))
    np.testing.assert_array_equal(np.asarray(planned.steps), np.asarray(states.steps))
    # constants fold and a while_loop body fuses differently from a lone jitted step; over the steps the
    # discrete worst-point picks of the clearance rows amplify last-bit differences to ~1e-7 (as in
    # test_planner.assert_states_close); a wrong gain or a mixed-up pose differs by orders more.
    # best_residual/best_step are left out: a hysteresis record (updated when the residual drops below
    # 0.9 x its best) whose crossing may move by a step under such rounding; the give-up test covers them.
    def plain(s):
        return s._replace(best_residual=None, best_step=None)

    for a, b in zip(jax.tree_util.tree_leaves(plain(planned)), jax.tree_util.tree_leaves(plain(states))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6)


def test_compaction_changes_no_result(sphere, monkeypatch):
    problem, grid = sphere
    config = PlannerConfig(max_steps=300, give_up_steps=40, give_up_ratio=1.0)
    monkeypatch.setattr(pl, "COMPACT_FACTOR", 2)
    # the poses of this grid converge between steps 20 and 22: chunks of one step see them finish apart
    compacted, timing = pl.plan(problem, grid.palm_pos, grid.palm_rot, config, chunk_steps=1, min_rows=1)
    whole, whole_timing = pl.plan(problem, grid.palm_pos, grid.palm_rot, config, chunk_steps=1, compact=False)
    assert len(timing["buckets"]) > 1 and timing["buckets"][-1] < len(grid.palm_pos)  # it did compact
    assert whole_timing["buckets"] == [len(grid.palm_pos)] and timing["pose_steps"] < whole_timing["pose_steps"]
    np.testing.assert_array_equal(np.asarray(compacted.reason), np.asarray(whole.reason))
    np.testing.assert_array_equal(np.asarray(compacted.steps), np.asarray(whole.steps))
    for a, b in zip(jax.tree_util.tree_leaves(compacted), jax.tree_util.tree_leaves(whole)):
        # each pose's step is vmapped, so its numbers hardly depend on the batch: ~1e-10 after 300 steps
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-8, atol=1e-9)
    # a compaction floor of the whole batch (what a GPU's automatic floor does to a small grid) keeps one
    # shape: the very program of compact=False, so the same numbers bit for bit and no new compile
    floored, floored_timing = pl.plan(problem, grid.palm_pos, grid.palm_rot, config, chunk_steps=1,
                                      min_rows=len(grid.palm_pos))
    assert floored_timing["buckets"] == [len(grid.palm_pos)] and floored_timing["compiles"] == 0
    for a, b in zip(jax.tree_util.tree_leaves(floored), jax.tree_util.tree_leaves(whole)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_compaction_floor_and_bucket():
    assert pl.compaction_floor(0, "cpu") == pl.CPU_MIN_ROWS == 16 and pl.compaction_floor(0, "gpu") == pl.ACCELERATOR_MIN_ROWS
    assert pl.compaction_floor(0, "tpu") == pl.ACCELERATOR_MIN_ROWS and pl.compaction_floor(64, "gpu") == 64
    assert pl.compaction_bucket(9, 400, 1, 1) == 16  # 16 * 4 <= 400: re-pack
    assert pl.compaction_bucket(150, 400, 1, 1) is None  # 256 * 4 > 400: keep the batch
    assert pl.compaction_bucket(9, 400, 1, 1024) is None  # the GPU floor: a 400-pose grid keeps one shape
    assert pl.compaction_bucket(9, 65536, 1, 1024) == 1024  # a large batch still shrinks, down to the floor
    assert pl.compaction_bucket(3, 64, 4, 1) == 4 and pl.compaction_bucket(3, 64, 4, 2) == 8  # multiples of the devices
    assert pl.compaction_bucket(3, 64, 4, 3) == 16  # the floor rounds up to a power of two per batch


def test_give_up_rule_stops_poses_without_progress(sphere):
    problem, grid = sphere
    poses = (grid.palm_pos[:4], grid.palm_rot[:4])
    config = PlannerConfig(max_steps=80, give_up_steps=10, give_up_ratio=0.5)  # strict: most poses give up
    states, _ = pl.plan(problem, *poses, config, chunk_steps=40)
    reason, steps, best = (np.asarray(x) for x in (states.reason, states.steps, states.best_step))
    gave_up = reason == pl.NO_PROGRESS
    assert gave_up.any() and np.all(steps[gave_up] - best[gave_up] == config.give_up_steps)
    assert np.all(steps[gave_up] < config.max_steps)
    off, _ = pl.plan(problem, *poses, dataclasses.replace(config, give_up_steps=0), chunk_steps=40)
    assert not np.any(np.asarray(off.reason) == pl.NO_PROGRESS)


def test_quality_friction_is_traced(compiles_during):
    rng = np.random.default_rng(0)
    points = rng.normal(size=(5, 3, 3))
    normals = -points / np.linalg.norm(points, axis=-1, keepdims=True)
    first = epsilon_batch(points, normals, np.zeros(3), 2.0, QualityConfig(friction=0.6))
    size = _epsilon_batch._cache_size()
    second, count = compiles_during(epsilon_batch, points, normals, np.zeros(3), 2.0, QualityConfig(friction=0.3))
    assert count == 0 and _epsilon_batch._cache_size() == size
    assert np.all(np.asarray(second) <= np.asarray(first)) and not np.allclose(first, second)


def test_compile_and_program_cache_dirs_follow_xdg_and_can_be_turned_off(monkeypatch, tmp_path):
    """The program cache (planners/program_cache.py) lives beside the compilation cache: a new
    ``$JAX_COMPILATION_CACHE_DIR`` (the benchmark harness's cold processes) starts with no programs."""
    from planners.cli import compilation_cache_dir, program_cache_dir

    for name in ("JAX_COMPILATION_CACHE_DIR", "GPIS_GRASP_NO_CACHE", "GPIS_GRASP_PROGRAM_CACHE_DIR"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compilation_cache_dir() == str(tmp_path / "gpis-grasp" / "jax")
    assert program_cache_dir() == str(tmp_path / "gpis-grasp" / "programs")
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert compilation_cache_dir().endswith(".cache/gpis-grasp/jax")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "mine") + "/")
    assert compilation_cache_dir() == str(tmp_path / "mine") + "/"
    assert program_cache_dir() == str(tmp_path / "mine") + ".programs"
    monkeypatch.setenv("GPIS_GRASP_PROGRAM_CACHE_DIR", str(tmp_path / "p"))
    assert program_cache_dir() == str(tmp_path / "p")
    monkeypatch.setenv("GPIS_GRASP_NO_CACHE", "1")
    assert compilation_cache_dir() is None and program_cache_dir() is None


def test_importing_the_library_leaves_the_compile_and_program_caches_off():
    import subprocess
    import sys

    code = ("import planners.sweep, planners.cli, jax; from planners import program_cache; "
            "print(jax.config.jax_compilation_cache_dir, program_cache.directory())")
    env = {k: v for k, v in __import__("os").environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.strip().splitlines()[-1] == "None None"


def test_the_multi_device_cpu_loop_calls_no_lapack(sphere):
    """Traced as multi-device programs are (``planners.ik.plain_cholesky``), the CPU loop holds no
    custom call: batched LAPACK calls inside it blocked XLA's shared thread pool and deadlocked sweeps
    on as many forced CPU devices as cores. A single-device loop keeps LAPACK (faster)."""
    import re

    from planners.ik import plain_cholesky

    problem, grid = sphere
    states = pl.initial_states(problem, grid.palm_pos[:4], grid.palm_rot[:4], CONFIG)
    def lower():  # a fresh function each time: jit's trace cache is keyed on the function
        return jax.jit(lambda s, p, c: pl.advance(s, p, c, 5, None)).lower(states, problem, CONFIG).as_text()

    with plain_cholesky():
        text = lower()
    assert not re.findall(r"custom_call", text), sorted(set(re.findall(r"custom_call @?\S+", text)))[:5]
    assert "lapack" in lower().lower()  # outside the context: LAPACK
