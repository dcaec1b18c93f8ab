"""The program cache (planners/program_cache.py): traced programs exported to disk and loaded again."""

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from planners import planner as pl
from planners import program_cache as pc
from planners.config import PlannerConfig

from made_problems import dora_sphere

CONFIG = PlannerConfig(max_steps=40)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sphere():
    problem, grid = dora_sphere(2)
    return problem, grid.palm_pos, grid.palm_rot


@pytest.fixture
def cache(tmp_path):
    before = pc.directory()
    pc.set_directory(tmp_path / "programs")
    pl.clear_compiled()
    yield tmp_path / "programs"
    pc.set_directory(before)
    pl.clear_compiled()


def _leaves(states):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(states)]


def test_a_loaded_program_plans_exactly_as_the_traced_one(sphere, cache, compiles_during):
    """First plan: the loop and the initial states are traced, exported and written. After the
    in-process caches are dropped (as in a new process), the second plan loads both (not traced)
    and gives the same bits; with the cache off, tracing gives the same bits too."""
    problem, pos, rot = sphere
    first, timing = pl.plan(problem, pos, rot, CONFIG, chunk_steps=20, compact=False)
    files = sorted(p.name.split("-")[0] for p in cache.glob("*.jaxexport"))
    assert files == ["advance", "initial_states"] and timing["compiles"] == 2
    assert all(oct(p.stat().st_mode & 0o044) == oct(0o044) for p in cache.glob("*.jaxexport"))  # readable by others
    pl.clear_compiled()
    second, _ = pl.plan(problem, pos, rot, CONFIG, chunk_steps=20, compact=False)
    loaded = list(pl._COMPILED.values()) + list(pl._init_batch._programs.values())
    assert loaded and not any(program.traced for program in loaded)
    for a, b in zip(_leaves(first), _leaves(second)):
        np.testing.assert_array_equal(a, b)
    # another loop length is another program (it closes over the length: a static of the key)
    longer, _ = pl.plan(problem, pos, rot, CONFIG, chunk_steps=40, compact=False)
    assert len(list(cache.glob("advance-*.jaxexport"))) == 2
    np.testing.assert_array_equal(np.asarray(longer.steps), np.asarray(first.steps))
    for a, b in zip(_leaves(first), _leaves(longer)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    pc.set_directory(None)
    pl.clear_compiled()
    plain, _ = pl.plan(problem, pos, rot, CONFIG, chunk_steps=20, compact=False)
    for a, b in zip(_leaves(first), _leaves(plain)):
        np.testing.assert_array_equal(a, b)
    assert np.any(np.asarray(first.steps) > 0)


def test_the_key_holds_static_options_and_shapes_but_not_gains(sphere):
    problem, pos, rot = sphere
    states = pl.initial_states(problem, pos, rot, CONFIG)
    key = pc.program_key("advance", (states, problem, CONFIG, None))
    assert key == pc.program_key("advance", (states, problem, dataclasses.replace(CONFIG, beta=0.3), None))
    assert key != pc.program_key("advance", (states, problem, dataclasses.replace(CONFIG, max_steps=41), None))
    assert key != pc.program_key("advance", (states, problem, dataclasses.replace(CONFIG, collision_gain=0.0), None))
    fewer = jax.tree_util.tree_map(lambda x: x[:2], states)
    assert key != pc.program_key("advance", (fewer, problem, CONFIG, None))
    assert key != pc.program_key("other", (states, problem, CONFIG, None))


def test_an_unreadable_file_is_traced_and_written_anew(sphere, cache):
    problem, pos, rot = sphere
    args = (problem, jnp.asarray(pos), jnp.asarray(rot),
            jnp.broadcast_to(problem.hand.q_star, (len(pos), problem.hand.q_star.shape[0])), CONFIG, None)
    path = cache / f"initial_states-{pc.program_key('initial_states', args)}.jaxexport"
    cache.mkdir(parents=True)
    path.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00not a program")
    program = pc.compile_program("initial_states", pl._init_batch_fn, args)
    assert program.traced and path.stat().st_size > 1000
    again = pc.compile_program("initial_states", pl._init_batch_fn, args)
    assert not again.traced
    for a, b in zip(_leaves(program(*args)), _leaves(again(*args))):
        np.testing.assert_array_equal(a, b)


def test_another_process_computes_the_same_key(sphere):
    """The key is a hash of pickled pytree structure: it must not depend on the process (ids, order)."""
    script = (
        "import jax, jax.numpy as jnp, numpy as np\n"
        "jax.config.update('jax_enable_x64', True)\n"
        "from gpis_jax import gpis as gp\n"
        "from gpis_jax.objects import load_object, sample_surface\n"
        "from hands.kinematics import load_hand\n"
        "from planners import planner as pl, program_cache as pc\n"
        "from planners.config import PlannerConfig\n"
        "s = sample_surface(load_object('sphere'), count=60, seed=0)\n"
        "m, _ = gp.fit(s.points, s.normals)\n"
        "p = pl.make_problem(load_hand('dora'), m, s.points, jnp.float64)\n"
        "st = jax.eval_shape(lambda: pl._init_batch_fn(p, jnp.zeros((4, 3)), jnp.zeros((4, 3, 3)),"
        " jnp.zeros((4, p.hand.q_star.shape[0])), PlannerConfig(max_steps=40)))\n"
        "print(pc.program_key('advance', (st, p, PlannerConfig(max_steps=40), None)))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, check=True, timeout=300)
    problem, pos, rot = sphere
    states = jax.eval_shape(lambda: pl._init_batch_fn(problem, jnp.zeros((4, 3)), jnp.zeros((4, 3, 3)),
                                                     jnp.zeros((4, problem.hand.q_star.shape[0])), CONFIG))
    assert out.stdout.strip().splitlines()[-1] == pc.program_key("advance", (states, problem, CONFIG, None))



def test_static_values_and_scalar_kinds_are_part_of_the_key(cache):
    x = jnp.arange(3.0)
    programs = [pc.compile_program("scaled", lambda a, n=n: a * n, (x,), static=(n,)) for n in (1, 5)]
    assert all(p.traced for p in programs)
    np.testing.assert_array_equal(programs[1](x), 5 * np.arange(3.0))
    assert pc.compile_program("scaled", lambda a: a * 5, (x,), static=(5,)).traced is False  # loaded
    assert pc._leaf_aval(2.0)[2] and not pc._leaf_aval(np.float64(2.0))[2] and not pc._leaf_aval(True)[2]
    scale = pc.cached_jit("scale", lambda a, s: a * s)
    assert scale(x, 2.0).dtype == x.dtype and scale(x.astype(jnp.float32), np.float64(2.0)).dtype == jnp.float64
    assert scale._cache_size() == 2


def test_a_folder_others_can_write_to_is_not_used(sphere, cache, recwarn):
    cache.mkdir(parents=True)
    cache.chmod(0o777)
    program = pc.compile_program("open", lambda a: a + 1, (jnp.ones(2),))
    assert program.traced and not list(cache.iterdir())
