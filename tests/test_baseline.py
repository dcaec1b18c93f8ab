"""The joint-space baseline (planners/baseline.py), checked against host-side references.

The fixed-palm mode equals an independent re-implementation of the previous baseline (MuJoCo C
kinematics, NumPy crossings); from the same grid, where the fixed palm grasps nothing, the approach
search grasps the box, judged independently of the sweep code (MuJoCo C kinematics, the mesh
distance, MuJoCo's self-collision, Qhull's epsilon) and its link checks hold; neither the seed nor
the mode nor the other fields recompile. (The first-crossing property of the fixed mode's contacts
is tests/test_sweep.py's.) Every search here has one shape (dora, a 3 x 3 grid around the box, 32
directions of 20 samples), so the file compiles the search once."""

import dataclasses
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from gpis_jax import gpis as gp
from gpis_jax.errors import ConfigError
from gpis_jax.mesh_distance import MeshDistance
from gpis_jax.pipeline import fit_object
from hands.collision import self_penetration_mujoco
from hands.kinematics import load_hand
from planners import baseline as bl
from planners.config import BaselineConfig, Config, GridConfig, config_from_dict
from planners.grid import palm_grid
from planners.planner import make_problem
from planners.quality import epsilon_qhull
from planners.result import torque_scale

CONFIG = Config(grid=GridConfig(num_azimuth=3, num_polar=3))
FIXED = BaselineConfig(approach="fixed", num_directions=32, closing_steps=20)
SEARCH = dataclasses.replace(FIXED, approach="search", approach_steps=4)


@pytest.fixture(scope="module")
def scene():
    """dora and the box as ``run_sweep`` builds them (float32), the grid, the mesh distance, and the
    two searches from the grid."""
    model, _, samples, source = fit_object("box", CONFIG.gpis)
    hand = load_hand("dora")
    model = model.astype(jnp.float32)
    grid = palm_grid(hand, samples.points, np.asarray(model.centre), CONFIG.grid)
    problem = make_problem(hand, model, samples.points, jnp.float32)
    poses = (grid.palm_pos, grid.palm_rot)
    first, fixed_timing = bl._search_batch._cache_size(), {}
    fixed = jax.block_until_ready(bl.search(problem, *poses, FIXED, CONFIG.planner, timing=fixed_timing))
    compiled = bl._search_batch._cache_size()
    if compiled > first:  # this module compiled the search (not an earlier test file): it is counted as such
        assert fixed_timing["compile_s"] > 0.0
    searched = jax.block_until_ready(bl.search(problem, *poses, SEARCH, CONFIG.planner))
    assert bl._search_batch._cache_size() == compiled  # one compilation serves both modes
    return SimpleNamespace(hand=hand, model=model, grid=grid, problem=problem, poses=poses, source=source,
                           surface_points=np.asarray(samples.points), fixed=fixed, searched=searched)


# ------------------------------------------------------------------------ host-side references

_DATA: dict = {}


def host_kinematics(hand, q):
    """MuJoCo C kinematics at hand q (dof,): an ``MjData`` in the palm frame (one per hand, reused)."""
    data = _DATA.setdefault(hand.name, mujoco.MjData(hand.mj_model))
    data.qpos[np.asarray(hand.qpos_adr)] = np.asarray(q, float)
    mujoco.mj_kinematics(hand.mj_model, data)
    return data


def host_tips(hand, palm_pos, palm_rot, q):
    """World fingertips and pad normals (n, 3), (n, 3), as ``hands.kinematics.fingertip_frames``."""
    data = host_kinematics(hand, q)
    sites = np.asarray(hand.tip_site_ids)
    rot = data.site_xmat[sites].reshape(-1, 3, 3)
    normals = np.einsum("nij,nj->ni", rot, np.asarray(hand.tip_normal_axes, float))
    return palm_pos + data.site_xpos[sites] @ palm_rot.T, normals @ palm_rot.T


def host_link_points(hand, palm_pos, palm_rot, q):
    """World link sample points (P, 3), as ``hands.kinematics.link_points``."""
    data = host_kinematics(hand, q)
    body = np.asarray(hand.link_point_body)
    offsets = np.asarray(hand.link_point_offsets, float)
    palm_frame = data.xpos[body] + np.einsum("pij,pj->pi", data.xmat[body].reshape(-1, 3, 3), offsets)
    return palm_pos + palm_frame @ palm_rot.T


@jax.jit
def _gpis_at(model, points):
    """l, signed distance (m) and unit outward normal at world points (m, 3)."""
    return jax.vmap(lambda p: (gp.value(model, p), gp.signed_distance(model, p), gp.surface(model, p)[1]))(points)


def gpis_at(model, points):
    points = np.asarray(points, np.float32)
    return tuple(np.asarray(x, np.float64).reshape(points.shape[:-1] + np.shape(x)[1:])
                 for x in _gpis_at(model, jnp.asarray(points.reshape(-1, 3))))


def previous_baseline(scene, config: BaselineConfig):
    """The previous baseline, re-implemented on the host for every pose: per direction, per finger,
    the first outside-to-inside crossing of the fingertip on ``clip(q* + t d span)``, t in [0, 1]
    (samples, then bisection), a tip that starts inside having none; per finger the candidate of
    smallest normal error. Returns found (B, n), normal error (B, n) rad, q (B, dof)."""
    hand, model = scene.hand, scene.model
    lower, upper, q_star = (np.asarray(a, float) for a in (hand.q_lower, hand.q_upper, hand.q_star))
    finger_of_joint = np.asarray(hand.finger_of_joint)
    directions = bl.closing_directions(hand.dof, config)
    span = upper - lower
    palm_pos, palm_rot = scene.poses
    batch, count, n = len(palm_pos), len(directions), hand.n_fingers

    sites, adr = np.asarray(hand.tip_site_ids), np.asarray(hand.qpos_adr)
    data = host_kinematics(hand, q_star)

    def values(t):  # t (B, D, n) -> l at every fingertip (B, D, n), and the joints (B, D, dof)
        q = np.clip(q_star + t[..., finger_of_joint] * directions[None] * span, lower, upper)
        tips = np.empty((batch, count, n, 3))
        for b, k in np.ndindex(batch, count):
            data.qpos[adr] = q[b, k]
            mujoco.mj_kinematics(hand.mj_model, data)
            tips[b, k] = data.site_xpos[sites]
        tips = palm_pos[:, None, None] + np.einsum("bij,bdnj->bdni", palm_rot, tips)
        return gpis_at(model, tips)[0], q

    ts = np.linspace(0.0, 1.0, config.closing_steps)
    sampled = np.stack([values(np.full((batch, count, n), t))[0] for t in ts])  # (T, B, D, n)
    crossing = (sampled[:-1] > 0) & (sampled[1:] <= 0)
    first = np.argmax(crossing, axis=0)
    lo, hi = ts[first], ts[first + 1]
    for _ in range(config.bisection_steps):
        mid = 0.5 * (lo + hi)
        outside = values(mid)[0] > 0
        lo, hi = np.where(outside, mid, lo), np.where(outside, hi, mid)
    _, q = values(hi)
    found = crossing.any(axis=0) & (sampled[0] > 0)
    error = np.full((batch, count, n), np.pi)
    for b in range(batch):
        for k in range(count):
            tips, pads = host_tips(hand, palm_pos[b], palm_rot[b], q[b, k])
            normals = gpis_at(model, tips)[2]
            error[b, k] = np.where(found[b, k], np.arccos(np.clip(np.sum(pads * -normals, axis=1), -1, 1)), np.pi)
    best = np.argmin(error, axis=1)  # (B, n)
    rows = np.arange(batch)[:, None]
    return (found[rows, best, np.arange(n)], error[rows, best, np.arange(n)],
            q[rows, best[:, finger_of_joint], np.arange(hand.dof)])


def feasible_on_host(scene, state):
    """The sweep's ``feasible`` (planners/result.py), judged with host tools: every fingertip within
    ``position_tol + surface_tol`` of the GPIS zero level and joints in limits; no link point deeper
    than ``penetration_tol`` in the mesh; MuJoCo's self-penetration below it; Qhull's epsilon > 0."""
    hand, planner, tol = scene.hand, CONFIG.planner, CONFIG.evaluation.penetration_tol
    palm_pos, palm_rot, q = (np.asarray(x, float) for x in (state.palm_pos, state.palm_rot, state.q))
    mesh = MeshDistance(scene.source.mesh, name=scene.source.name)
    scale = torque_scale(scene.surface_points, scene.model.centre)
    self_depth, _ = self_penetration_mujoco(hand, q)
    feasible = []
    for b in range(len(q)):
        tips, _ = host_tips(hand, palm_pos[b], palm_rot[b], q[b])
        _, distance, normals = gpis_at(scene.model, tips)
        within = np.all(q[b] >= np.asarray(hand.q_lower) - 1e-6) and np.all(q[b] <= np.asarray(hand.q_upper) + 1e-6)
        on_surface = within and np.all(np.abs(distance) <= planner.position_tol + planner.surface_tol)
        collision_free = -np.min(mesh(host_link_points(hand, palm_pos[b], palm_rot[b], q[b]))) < tol
        closure = on_surface and epsilon_qhull(tips, -normals, np.asarray(scene.model.centre, float), scale,
                                               mu=CONFIG.quality.friction) > 0
        feasible.append(bool(on_surface and collision_free and self_depth[b] < tol and closure))
    return np.array(feasible)


# ---------------------------------------------------------------------------------------- tests

def test_fixed_mode_is_the_previous_baseline(scene, compiles_during):
    """``approach = "fixed"`` keeps the palm at the grid pose and returns, per finger, the previous
    baseline's contact (the host re-implementation); the search-only fields change nothing in it."""
    state = scene.fixed
    np.testing.assert_array_equal(np.asarray(state.palm_pos), scene.poses[0].astype(np.float32))
    np.testing.assert_array_equal(np.asarray(state.palm_rot), scene.poses[1].astype(np.float32))
    found, error, q = previous_baseline(scene, FIXED)
    reported = np.asarray(state.normal_error, float)
    assert found.sum() >= 8  # contacts exist: the comparison is not vacuous
    np.testing.assert_array_equal(reported < np.pi, found)
    np.testing.assert_allclose(reported[found], error[found], atol=np.radians(0.5))  # float32 vs float64 near edges
    finger_of_joint = np.asarray(scene.hand.finger_of_joint)
    joints = found[:, finger_of_joint]
    np.testing.assert_allclose(np.asarray(state.q, float)[joints], q[joints], atol=2e-3)  # float32 vs float64 crossings
    np.testing.assert_array_equal(np.asarray(state.reason) == 1, np.all(reported < np.radians(CONFIG.planner.normal_tol_deg), axis=1))

    inert = dataclasses.replace(FIXED, approach_steps=5, approach_depth=0.4, penetration_tol=0.0)
    other, count = compiles_during(bl.search, scene.problem, *scene.poses, inert, CONFIG.planner)
    assert count == 0
    for name, a, b in zip(state._fields, state, other):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)


def test_search_grasps_where_the_fixed_palm_cannot(scene):
    """From the same grid, where the fixed palm grasps nothing (its fingers reach only the near face
    of the box, or cut into it), the approach search finds feasible grasps, judged on the host; its palm only advances
    along its approach axis, up to ``approach_depth * d_tip``; every contact it accepts passes its
    link check, and the palm stops before it enters the object."""
    hand, grid, state = scene.hand, scene.grid, scene.searched
    assert not feasible_on_host(scene, scene.fixed).any()
    feasible = feasible_on_host(scene, state)
    assert feasible.sum() >= 2, f"feasible from {feasible.sum()} of {len(feasible)} poses"

    np.testing.assert_array_equal(np.asarray(state.palm_rot), grid.palm_rot.astype(np.float32))
    approach = np.einsum("bij,j->bi", grid.palm_rot, np.asarray(hand.approach_axis, float))
    moved = np.asarray(state.palm_pos, float) - grid.palm_pos
    depth = np.sum(moved * approach, axis=1)
    np.testing.assert_allclose(moved, depth[:, None] * approach, atol=1e-5)  # along the approach axis only
    assert np.all(depth >= -1e-6) and np.all(depth <= SEARCH.approach_depth * bl.fingertip_standoff(hand) + 1e-5)
    assert np.all(depth[feasible] > 1e-3)  # the approach is what grasps

    finger_of_point = np.asarray(hand.link_point_finger)
    slack = 2e-5  # m: the search's float32 kinematics and GPIS against the host's float64 kinematics
    accepted = np.asarray(state.normal_error) < np.pi
    assert accepted.all(axis=1).sum() >= feasible.sum()
    for b in range(len(depth)):
        points = host_link_points(hand, *(np.asarray(x[b], float) for x in (state.palm_pos, state.palm_rot, state.q)))
        inside = -gpis_at(scene.model, points)[0] * float(scene.model.scale)  # the check's first-order depth
        assert inside[finger_of_point < 0].max() <= SEARCH.penetration_tol + slack, f"pose {b}: the palm is inside"
        for finger in np.nonzero(accepted[b])[0]:
            assert inside[finger_of_point == finger].max() <= SEARCH.penetration_tol + slack, (b, finger)


def test_seed_mode_and_other_fields_do_not_recompile(scene, compiles_during):
    """Only the shapes (directions, samples, bisections) are static: the seed, the mode (the fixture
    ran both), the depth count and the floats reuse the one compilation, and each changes the result."""
    one = dataclasses.replace(SEARCH, approach_steps=1)  # cheaper runs: the depth count is traced too
    states = []
    for config in (one, dataclasses.replace(one, seed=3),
                   dataclasses.replace(SEARCH, approach_steps=2, approach_depth=0.6, penetration_tol=0.004)):
        timing = {}
        state, count = compiles_during(bl.search, scene.problem, *scene.poses, config, CONFIG.planner, timing=timing)
        assert count == 0, f"{config} recompiled"
        assert timing["compile_s"] == 0.0 and timing["run_s"] > 0.0  # nothing compiled, and it says so
        states.append(np.asarray(state.q))
    for k, q in enumerate(states):
        assert not np.array_equal(q, np.asarray(scene.searched.q)), k
    assert not np.array_equal(states[1], states[0])  # the seed draws other directions


def test_config_names_the_valid_modes():
    with pytest.raises(ConfigError, match=r"approach must be 'fixed' or 'search', got 'side'"):
        config_from_dict({"baseline": {"approach": "side"}})
    with pytest.raises(ConfigError, match="approach_steps must be >= 1"):
        config_from_dict({"baseline": {"approach_steps": 0}})
