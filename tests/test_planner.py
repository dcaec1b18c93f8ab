"""The planner: Jacobians vs autodiff, the IK and attractor steps, the loop, batching, safety."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpis_jax import gpis as gp
from gpis_jax.objects import load_object, sample_surface
from hands.kinematics import fingertip_frames, hand_jacobian, load_hand
from hands.se3 import integrate_palm_pose, orthonormalize, so3_exp
from planners import attractors as att
from planners.config import GridConfig, PlannerConfig
from planners.grid import palm_grid
from planners.ik import damped_pinv, ik_velocity, task_deviation, task_jacobian, task_value
from planners.planner import CONVERGED, advance, initial_states, make_problem, plan, plan_step, plan_trace

CONFIG = PlannerConfig(max_steps=400)
# Eager MJX is slow op-by-op dispatch: jit what the tests call directly.
frames_jit = jax.jit(fingertip_frames)
jacobian_jit = jax.jit(hand_jacobian)


@pytest.fixture(scope="module")
def dora():
    return load_hand("dora")


@pytest.fixture(scope="module")
def sphere_problem(dora):
    samples = sample_surface(load_object("sphere"), count=60, seed=0)
    model, _ = gp.fit(samples.points, samples.normals)
    return make_problem(dora, model, samples.points, jnp.float64), samples


@pytest.fixture(scope="module")
def sphere_grid(sphere_problem):
    problem, samples = sphere_problem
    return palm_grid(problem.hand, samples.points, np.asarray(problem.gpis.centre), GridConfig(num_azimuth=4, num_polar=4))


def random_configuration(hand, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(np.asarray(hand.q_lower), np.asarray(hand.q_upper))
    rot = np.asarray(so3_exp(jnp.asarray(rng.normal(size=3))))
    return jnp.asarray(rng.normal(size=3) * 0.1), jnp.asarray(rot), jnp.asarray(q)


def test_task_jacobian_eq51_52_equals_autodiff(dora):
    palm_pos, palm_rot, q = random_configuration(dora, 0)
    target_normal = jnp.asarray(np.random.default_rng(1).normal(size=(dora.n_fingers, 3)))
    target_normal = target_normal / jnp.linalg.norm(target_normal, axis=1, keepdims=True)

    def task_of_control(control):
        pos, rot = integrate_palm_pose(palm_pos, palm_rot, control[:6])
        tips, normals = fingertip_frames(dora, pos, rot, q + control[6:])
        return task_value(tips, normals, target_normal)

    autodiff = jax.jit(jax.jacfwd(task_of_control))(jnp.zeros(6 + dora.dof))
    _, normals = frames_jit(dora, palm_pos, palm_rot, q)
    closed = task_jacobian(normals, target_normal) @ jacobian_jit(dora, palm_pos, palm_rot, q)
    np.testing.assert_allclose(closed, autodiff, atol=1e-9)


def test_attractor_derivatives_are_world_unit_jacfwd(sphere_problem):
    problem, samples = sphere_problem
    point = jnp.asarray(samples.points[5] * 1.05)
    surface = gp.surface_derivatives(problem.gpis, point)
    np.testing.assert_allclose(surface.dl_dp, jax.grad(lambda p: gp.mean(problem.gpis, p)[0])(point), rtol=1e-9)
    np.testing.assert_allclose(surface.dn_dp, jax.jacfwd(lambda p: gp.surface(problem.gpis, p)[1])(point), atol=1e-7)


def test_damped_pinv_matches_pinv_away_from_singularities():
    rng = np.random.default_rng(2)
    matrix = jnp.asarray(rng.normal(size=(12, 14)))
    np.testing.assert_allclose(damped_pinv(matrix, 1e-12), np.linalg.pinv(np.asarray(matrix)), atol=1e-8)


def test_the_cpu_cholesky_solve_equals_lapack():
    from jax.scipy.linalg import cho_factor, cho_solve

    from planners.ik import _cholesky_solve_unrolled

    rng = np.random.default_rng(3)
    for rows in (1, 12, 16):
        matrix = rng.normal(size=(rows, rows + 8))
        gram, rhs = jnp.asarray(matrix @ matrix.T + 1e-3 * np.eye(rows)), jnp.asarray(matrix)
        ours = jax.jit(_cholesky_solve_unrolled)(gram, rhs)
        np.testing.assert_allclose(ours, cho_solve(cho_factor(gram), rhs), rtol=1e-10, atol=1e-12)
        ours32 = _cholesky_solve_unrolled(gram.astype(jnp.float32), rhs.astype(jnp.float32))
        assert ours32.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(ours32)))


def test_null_space_leaves_primary_task_unchanged(dora):
    palm_pos, palm_rot, q = random_configuration(dora, 3)
    tips, normals = frames_jit(dora, palm_pos, palm_rot, q)
    target_normal = -normals
    jacobian = task_jacobian(normals, target_normal) @ jacobian_jit(dora, palm_pos, palm_rot, q)
    pinv = damped_pinv(jacobian, 1e-10)
    desired = jnp.asarray(np.random.default_rng(4).normal(size=6 + dora.dof))
    projected = desired - pinv @ (jacobian @ desired)
    assert float(jnp.linalg.norm(jacobian @ projected)) < 1e-6 * float(jnp.linalg.norm(desired))


@pytest.mark.parametrize("seed", range(5))
def test_ik_step_reduces_task_deviation(dora, seed):
    palm_pos, palm_rot, q = random_configuration(dora, 10 + seed)
    q = jnp.clip(q, dora.q_lower + 0.1, dora.q_upper - 0.1)
    tips, normals = frames_jit(dora, palm_pos, palm_rot, q)
    rng = np.random.default_rng(seed)
    targets = tips + jnp.asarray(rng.normal(size=tips.shape) * 0.01)
    target_normal = normals + jnp.asarray(rng.normal(size=normals.shape) * 0.3)
    target_normal = target_normal / jnp.linalg.norm(target_normal, axis=1, keepdims=True)
    before = task_deviation(tips, normals, targets, target_normal)
    config = dataclasses.replace(CONFIG, alpha=0.2, beta=0.0)
    step = ik_velocity(jacobian_jit(dora, palm_pos, palm_rot, q), before, tips, normals, target_normal, q,
                       dora.q_lower, dora.q_upper, dora.q_star, jnp.zeros(3), config)
    pos, rot = integrate_palm_pose(palm_pos, palm_rot, step[:6])
    tips2, normals2 = frames_jit(dora, pos, rot, jnp.clip(q + step[6:], dora.q_lower, dora.q_upper))
    after = task_deviation(tips2, normals2, targets, target_normal)
    assert float(jnp.linalg.norm(after)) < float(jnp.linalg.norm(before))


def test_se3_integration_stays_orthonormal():
    rot = jnp.eye(3)
    pos = jnp.zeros(3)
    rng = np.random.default_rng(0)
    for twist in rng.normal(size=(500, 6)) * 0.2:
        pos, rot = integrate_palm_pose(pos, rot, jnp.asarray(twist))
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-10)
    assert float(jnp.linalg.det(rot)) == pytest.approx(1.0, abs=1e-10)
    drifted = rot + 1e-3 * jnp.asarray(rng.normal(size=(3, 3)))
    fixed = orthonormalize(drifted)
    np.testing.assert_allclose(fixed.T @ fixed, np.eye(3), atol=1e-12)


def test_attractor_init_lands_on_surface_along_ray(sphere_problem):
    problem, _ = sphere_problem
    tip = problem.gpis.centre + jnp.array([0.1, 0.02, -0.01])
    start = att.init_attractor(problem.gpis, tip, problem.surface_points, CONFIG)
    assert abs(float(gp.value(problem.gpis, start))) < 1e-4
    direction = (tip - problem.gpis.centre) / jnp.linalg.norm(tip - problem.gpis.centre)
    offset = start - problem.gpis.centre
    np.testing.assert_allclose(offset / jnp.linalg.norm(offset), direction, atol=1e-6)
    assert float(jnp.linalg.norm(offset)) == pytest.approx(0.04, abs=1.5e-3)  # sphere radius


def nearest_to_segment(candidates, start, end):
    """Brute force: index of the row of ``candidates`` (m, 3) nearest to the segment start-end, and
    the gap (m) between the nearest and the second-nearest distance."""
    candidates, start, end = (np.asarray(a, dtype=np.float64) for a in (candidates, start, end))
    axis = end - start
    t = np.clip((candidates - start) @ axis / max(axis @ axis, 1e-30), 0.0, 1.0)
    distance = np.linalg.norm(candidates - (start + t[:, None] * axis), axis=1)
    order = np.argsort(distance)
    return int(order[0]), float(distance[order[1]] - distance[order[0]])


def test_attractor_init_falls_back_to_sample_nearest_the_ray_segment(sphere_problem):
    """No sign change on the fingertip-to-interior ray (fingertip inside): the start is exactly the
    training surface sample nearest to that segment."""
    problem, _ = sphere_problem
    gpis, samples = problem.gpis, np.asarray(problem.surface_points)
    interior = np.asarray(gpis.interior)
    rng = np.random.default_rng(7)
    directions = rng.normal(size=(6, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    # inside the 4 cm sphere at several depths, plus the degenerate zero-length ray (tip = interior)
    tips = np.concatenate([interior + directions * np.linspace(0.005, 0.034, 6)[:, None], interior[None]])
    value_along = jax.jit(jax.vmap(jax.vmap(lambda p: gp.value(gpis, p))))
    ts = np.linspace(0.0, 1.0, 200)[:, None]
    rays = tips[:, None, :] + ts * (interior - tips)[:, None, :]
    assert np.all(np.asarray(value_along(jnp.asarray(rays))) < 0)  # precondition: no sign change
    starts = jax.jit(jax.vmap(lambda tip: att.init_attractor(gpis, tip, problem.surface_points, CONFIG)))(jnp.asarray(tips))
    for tip, start in zip(tips, np.asarray(starts)):
        expected, gap = nearest_to_segment(samples, tip, interior)
        assert gap > 1e-6  # a unique nearest sample, so the comparison is exact
        np.testing.assert_array_equal(start, samples[expected])


def test_attractor_fallback_measures_distance_to_the_segment_not_its_ends(sphere_problem):
    """Candidates placed so that the nearest to the segment differs from the nearest to the
    fingertip, to the interior point and to the unclipped line: only the segment rule picks index 0."""
    problem, _ = sphere_problem
    gpis = problem.gpis
    interior = np.asarray(gpis.interior)
    tip = interior + np.array([0.03, 0.0, 0.0])  # inside the sphere: no sign change on the ray
    candidates = np.array([
        interior + [0.015, 0.004, 0.0],     # 4 mm from the middle of the segment: the answer
        tip + [0.0045, 0.0, 0.0001],        # 4.5 mm beyond the tip: nearest to the fingertip
        interior + [-0.005, 0.0, 0.0],      # on the line, 5 mm beyond the interior end: nearest to the line
        interior + [-0.0045, 0.0, 0.0001],  # 4.5 mm beyond the interior end: nearest to the interior point
    ])
    expected, gap = nearest_to_segment(candidates, tip, interior)
    assert expected == 0 and gap > 4e-4
    axis = (interior - tip) / np.linalg.norm(interior - tip)
    off_line = (candidates - tip) - np.outer((candidates - tip) @ axis, axis)
    for other_rule in (candidates - tip, candidates - interior, off_line):
        assert np.argmin(np.linalg.norm(other_rule, axis=1)) != 0
    start = jax.jit(lambda t, c: att.init_attractor(gpis, t, c, CONFIG))(jnp.asarray(tip), jnp.asarray(candidates))
    np.testing.assert_array_equal(np.asarray(start), candidates[0])


def test_attractor_slides_to_opposing_normal_on_sphere(sphere_problem):
    problem, _ = sphere_problem
    fingertip_normal = jnp.array([0.0, 0.0, -1.0])  # pushing down: the attractor should go to the top
    point = problem.gpis.centre + 0.04 * jnp.array([0.6, 0.0, 0.8])
    config = dataclasses.replace(CONFIG, max_attractor_step=0.002)
    for _ in range(200):
        point = point + att.attractor_velocity(gp.surface_derivatives(problem.gpis, point), fingertip_normal, config)
    top = problem.gpis.centre + jnp.array([0.0, 0.0, 0.04])
    assert float(jnp.linalg.norm(point - top)) < 3e-3
    assert float(jnp.dot(gp.surface(problem.gpis, point)[1], fingertip_normal)) < -0.99


def test_plans_converge_on_sphere_with_opposing_normals(sphere_problem, sphere_grid):
    problem, _ = sphere_problem
    states, _ = plan(problem, sphere_grid.palm_pos, sphere_grid.palm_rot, CONFIG, chunk_steps=400)
    converged = np.asarray(states.reason) == CONVERGED
    assert converged.mean() >= 0.75
    tips, normals = jax.jit(jax.vmap(lambda p, r, q: fingertip_frames(problem.hand, p, r, q)))(states.palm_pos, states.palm_rot, states.q)
    surface_normals = jax.jit(jax.vmap(jax.vmap(lambda p: gp.surface(problem.gpis, p)[1])))(states.attractors)
    cosine = np.sum(np.asarray(normals) * np.asarray(surface_normals), axis=-1)[converged]
    assert np.all(cosine < -np.cos(np.deg2rad(CONFIG.normal_tol_deg)))
    radius = np.linalg.norm(np.asarray(tips) - np.asarray(problem.gpis.centre), axis=-1)[converged]
    np.testing.assert_allclose(radius, 0.04, atol=CONFIG.position_tol + 1.5e-3)
    q = np.asarray(states.q)
    assert np.all(q >= np.asarray(problem.hand.q_lower) - 1e-12) and np.all(q <= np.asarray(problem.hand.q_upper) + 1e-12)


SHORT = dataclasses.replace(CONFIG, max_steps=60)


@pytest.fixture(scope="module")
def batch_of_8(sphere_problem, sphere_grid):
    """8 initial states and the same batch after ``SHORT.max_steps`` steps of one jitted ``advance``."""
    problem, _ = sphere_problem
    states = initial_states(problem, sphere_grid.palm_pos[:8], sphere_grid.palm_rot[:8], SHORT)
    batched, _ = jax.jit(advance, static_argnums=(2, 3))(states, problem, SHORT, SHORT.max_steps)
    return states, batched


def assert_states_close(got, expected):
    # float64: a vmapped and a single step fuse differently, and 60 steps (with the discrete worst-point
    # picks of the clearance rows) amplify last-bit differences to ~1e-7 (rotation entries, metres);
    # mixing up poses of a batch would differ by orders more. The give-up record (best_residual,
    # best_step: set when the residual drops below 0.9 x its best) is a hysteresis whose crossing may
    # move by a step under such rounding, so it is left out (tests/test_compiles.py covers it).
    got, expected = (s._replace(best_residual=None, best_step=None) for s in (got, expected))
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(expected)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6)


def test_batched_equals_sequential(sphere_problem, batch_of_8):
    """The vmapped step equals the single-pose step, pose by pose, over 30 steps: with the default
    0.5 mm fingertip clearance more pad rows switch on, and over 60 steps a flip of their discrete
    worst-point pick moved a pose by up to 1.6e-4 (float64 rounding of two fusions, not a mix-up)."""
    problem, _ = sphere_problem
    states, _ = batch_of_8
    config = dataclasses.replace(SHORT, max_steps=30)
    step = jax.jit(lambda s: plan_step(s, problem, config)[0])
    batched_step = jax.jit(jax.vmap(lambda s: plan_step(s, problem, config)[0]))
    batched = states
    for _ in range(config.max_steps):
        batched = batched_step(batched)
    for i in range(8):
        single = jax.tree_util.tree_map(lambda x: x[i], states)
        for _ in range(config.max_steps):
            single = step(single)
        assert_states_close(single, jax.tree_util.tree_map(lambda x: x[i], batched))


def test_chunk_size_does_not_change_the_plan(sphere_problem, sphere_grid, batch_of_8):
    """``plan``'s ``chunk_steps`` (25 here, not dividing max_steps = 60) only sets how often progress
    is reported: the final states equal one uninterrupted loop's."""
    problem, _ = sphere_problem
    reports = []
    chunked, timing = plan(problem, sphere_grid.palm_pos[:8], sphere_grid.palm_rot[:8], SHORT,
                           progress=lambda done, steps: reports.append(steps), chunk_steps=25)
    assert_states_close(chunked, batch_of_8[1])
    assert reports == sorted(reports) and reports[0] <= 25 and timing["iterations"] == reports[-1]
    assert np.all(np.asarray(chunked.steps) <= SHORT.max_steps)
    with pytest.raises(ValueError, match="chunk_steps"):
        plan(problem, sphere_grid.palm_pos[:2], sphere_grid.palm_rot[:2], SHORT, chunk_steps=0)


def test_trace_records_decreasing_deviation(sphere_problem, sphere_grid):
    problem, _ = sphere_problem
    final, infos = plan_trace(problem, sphere_grid.palm_pos[5], sphere_grid.palm_rot[5], CONFIG, num_steps=150)
    assert infos.tip_pos.shape == (150, problem.hand.n_fingers, 3)
    assert infos.q.shape == (150, problem.hand.dof)
    assert infos.position_error[-1].mean() < infos.position_error[0].mean()
    assert np.all(np.isfinite(infos.attractors))


@pytest.mark.parametrize("where", ["centre", "far", "training_point"])
def test_step_is_finite_in_degenerate_places(sphere_problem, where):
    problem, samples = sphere_problem
    centre = np.asarray(problem.gpis.centre)
    palm = {"centre": centre, "far": centre + np.array([5.0, 0, 0]), "training_point": samples.points[0]}[where]
    states = initial_states(problem, palm[None], np.eye(3)[None], CONFIG)
    if where == "training_point":
        states = states._replace(attractors=jnp.broadcast_to(jnp.asarray(samples.points[0]), states.attractors.shape))
    step = jax.jit(jax.vmap(lambda s: plan_step(s, problem, CONFIG)[0]))
    for _ in range(20):
        states = step(states)
    for leaf in jax.tree_util.tree_leaves(states):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=float)))


def test_non_finite_step_is_discarded_and_flagged(sphere_problem, sphere_grid):
    from planners.planner import NUMERICAL

    problem, _ = sphere_problem
    states = initial_states(problem, sphere_grid.palm_pos[:2], sphere_grid.palm_rot[:2], CONFIG)
    poisoned = states._replace(attractors=states.attractors.at[0, 0, 0].set(jnp.nan))
    stepped = jax.jit(jax.vmap(lambda s: plan_step(s, problem, CONFIG)[0]))(poisoned)
    assert int(stepped.reason[0]) == NUMERICAL and bool(stepped.done[0])
    assert int(stepped.reason[1]) != NUMERICAL
    np.testing.assert_array_equal(np.asarray(stepped.palm_pos[0]), np.asarray(states.palm_pos[0]))
    assert np.all(np.isfinite(np.asarray(stepped.palm_pos))) and np.all(np.isfinite(np.asarray(stepped.q)))


def test_a_planning_step_traces_forward_kinematics_once(sphere_problem, sphere_grid, monkeypatch):
    """One MJX kinematics pass per step serves the fingertip task and the clearance rows (the step's
    traced program, hence its compile time, carried a second whole pass before), and the rows built
    from the step's pose equal those built from scratch (float64)."""
    from mujoco import mjx

    from hands.kinematics import pose_hand
    from planners.clearance import clearance_rows

    problem, _ = sphere_problem
    config = dataclasses.replace(CONFIG, jacobian="geometric")
    assert config.enabled("collision_gain") and config.enabled("self_collision_gain")
    state = jax.tree_util.tree_map(lambda x: x[0], initial_states(problem, sphere_grid.palm_pos[:1], sphere_grid.palm_rot[:1], config))
    state = state._replace(q=state.q + 0.3 * (problem.hand.q_upper - state.q))  # fingers closed: rows active
    calls = []
    kinematics = mjx.kinematics
    monkeypatch.setattr(mjx, "kinematics", lambda *args: calls.append(1) or kinematics(*args))
    jax.make_jaxpr(lambda s: plan_step(s, problem, config))(state)
    assert len(calls) == 1
    monkeypatch.undo()

    task = (problem.hand, problem.clearance_points, problem.spheres, problem.gpis)
    lattice = problem.value_grid  # as plan_step passes it
    shared = jax.jit(lambda s: clearance_rows(*task, s.palm_pos, s.palm_rot, s.q, config, value_grid=lattice,
                                              pose=pose_hand(problem.hand, s.palm_pos, s.palm_rot, s.q)))(state)
    alone = jax.jit(lambda s: clearance_rows(*task, s.palm_pos, s.palm_rot, s.q, config, value_grid=lattice))(state)
    assert np.any(np.asarray(alone.target) > 0)
    for got, expected in zip(shared, alone):
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
