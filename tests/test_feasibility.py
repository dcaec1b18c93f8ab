"""Grasps a hand can take: clearance tasks, opposition, spacing and the levels of success."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from gpis_jax.pipeline import fit_object
from hands.kinematics import load_hand, points_and_jacobian
from planners import attractors as att
from planners.clearance import clearance_points, clearance_rows
from planners.config import Config, ConfigError, GridConfig, apply_overrides, config_from_dict, load_config, shipped_config
from planners.grid import palm_grid
from planners.planner import CONVERGED, initial_states, make_problem, plan_step
from planners.quality import epsilon_batch
from planners.result import LEVELS, best_attempts, result_rates, summarize
from made_results import made_result
from planners.sweep import run_sweep

PAPER = load_config(shipped_config("paper"))


@pytest.fixture(scope="module")
def dora():
    return load_hand("dora")


@pytest.fixture(scope="module")
def sphere_problem(dora):
    fitted = fit_object("sphere")
    return make_problem(dora, fitted.model, fitted.samples.points, jnp.float64), fitted


def _state_at(problem, palm_pos, palm_rot):
    states = initial_states(problem, np.asarray(palm_pos)[None], np.asarray(palm_rot)[None], Config().planner)
    return jax.tree_util.tree_map(lambda x: x[0], states)


def test_points_jacobian_matches_mujoco_c(dora):
    points = clearance_points(dora)
    rng = np.random.default_rng(0)
    q = rng.uniform(np.asarray(dora.q_lower), np.asarray(dora.q_upper))
    palm_rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    palm_rot *= np.linalg.det(palm_rot)
    palm_pos = rng.normal(size=3) * 0.1
    positions, jacobian = points_and_jacobian(dora, palm_pos, palm_rot, q, points.body, points.offset)
    model, data = dora.mj_model, mujoco.MjData(dora.mj_model)
    data.qpos[np.asarray(dora.qpos_adr)] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    for k in np.linspace(0, len(points.body) - 1, 12).astype(int):
        body = points.body[k]
        point_palm = data.xpos[body] + data.xmat[body].reshape(3, 3) @ points.offset[k]
        np.testing.assert_allclose(positions[k], palm_pos + palm_rot @ point_palm, atol=1e-12)
        jacp = np.zeros((3, model.nv))
        mujoco.mj_jac(model, data, jacp, None, point_palm, body)
        joints = palm_rot @ jacp[:, [model.jnt_dofadr[j] for j in dora.joint_ids]]
        np.testing.assert_allclose(jacobian[k, :, 6:], joints, atol=1e-12)
        # palm twist: v + w x (p - palm_pos), finite differences of the palm translation/rotation
        np.testing.assert_allclose(jacobian[k, :, :3], np.eye(3), atol=0)
        lever = positions[k] - palm_pos
        for axis in range(3):
            w = np.zeros(3)
            w[axis] = 1.0
            np.testing.assert_allclose(jacobian[k, :, 3 + axis], np.cross(w, lever), atol=1e-12)


def test_link_inside_sphere_is_pushed_out(sphere_problem):
    problem, fitted = sphere_problem
    hand = problem.hand
    config = dataclasses.replace(Config().planner, alpha=0.0, beta=0.0)  # only the clearance task acts
    # the palm (a non-fingertip link) sunk 1 cm into the sphere of radius 4 cm, facing the centre
    centre = np.asarray(fitted.model.centre)
    palm_rot = np.eye(3)
    approach = np.asarray(hand.approach_axis)
    palm_pos = centre - approach * 0.03
    state = _state_at(problem, palm_pos, palm_rot)
    rows = clearance_rows(hand, problem.clearance_points, problem.spheres, problem.gpis,
                          state.palm_pos, state.palm_rot, state.q, config)
    assert float(jnp.max(rows.object_violation)) > 0.005
    step = jax.jit(lambda s: plan_step(s, problem, config)[0])
    for _ in range(60):
        state = step(state)
    rows = clearance_rows(hand, problem.clearance_points, problem.spheres, problem.gpis,
                          state.palm_pos, state.palm_rot, state.q, config)
    assert float(jnp.max(rows.object_violation)) < 0.001


@pytest.mark.parametrize("name", ["dora", "allegro", "leap"])
def test_fingertip_clearance_points_cover_the_pads(name):
    """Every evaluation link point on a fingertip body has a clearance point of that body within 0.75 x
    TIP_CLEARANCE_POINT_SPACING (the coarse 20 mm set left 11-20 mm gaps: the Dora pad's side edges)."""
    from planners.clearance import TIP_CLEARANCE_POINT_SPACING

    hand = load_hand(name)
    points = clearance_points(hand)
    body, offset = np.asarray(points.body), np.asarray(points.offset)
    link_body, link_offset = np.asarray(hand.link_point_body), np.asarray(hand.link_point_offsets)
    tips = np.nonzero(np.asarray(hand.link_point_is_tip))[0]
    assert len(tips)
    gaps = [np.min(np.linalg.norm(offset[body == link_body[k]] - link_offset[k], axis=1)) for k in tips]
    assert max(gaps) <= 0.75 * TIP_CLEARANCE_POINT_SPACING


def test_a_plan_does_not_converge_while_a_link_is_inside(sphere_problem):
    """``clearance_tol``: with tolerances so wide that the paper's test passes at once, a pose whose
    palm sits 1 cm inside the sphere keeps running; with ``clearance_tol = inf`` (the paper's test
    alone) it converges on the first step."""
    problem, fitted = sphere_problem
    hand = problem.hand
    wide = dataclasses.replace(Config().planner, position_tol=10.0, normal_tol_deg=180.0, surface_tol=10.0)
    palm_pos = np.asarray(fitted.model.centre) - np.asarray(hand.approach_axis) * 0.03
    state = _state_at(problem, palm_pos, np.eye(3))
    strict, _ = plan_step(state, problem, wide)
    assert not bool(strict.done) and int(strict.steps) == 1
    loose, _ = plan_step(state, problem, dataclasses.replace(wide, clearance_tol=float("inf")))
    assert bool(loose.done) and int(loose.reason) == CONVERGED and int(loose.steps) == 0


def test_inactive_clearance_rows_leave_the_paper_step_unchanged(sphere_problem):
    problem, fitted = sphere_problem
    # 3 cm farther than the grid's rule, which puts the foremost fingertip on the object's bounding plane
    grid = palm_grid(problem.hand, fitted.samples.points, np.asarray(fitted.model.centre),
                     GridConfig(4, 4, standoff_margin=0.03))
    paper = dataclasses.replace(PAPER.planner)
    clearance_only = dataclasses.replace(paper, collision_gain=0.5, self_collision_gain=0.5)
    state = _state_at(problem, grid.palm_pos[5], grid.palm_rot[5])
    rows = clearance_rows(problem.hand, problem.clearance_points, problem.spheres, problem.gpis,
                          state.palm_pos, state.palm_rot, state.q, clearance_only)
    assert float(jnp.max(jnp.abs(rows.jacobian))) == 0.0  # far from everything: all rows inactive
    a = plan_step(state, problem, paper)[0]
    b = plan_step(state, problem, clearance_only)[0]
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-9, atol=1e-12)  # float64 rounding only


def test_simplex_projection_equals_the_sort_based_rule():
    """The sort-free projection (planners.attractors.project_to_simplex) against the textbook sort rule
    (Duchi et al. 2008) in float64, with ties, tiny and large entries, and one entry."""
    def by_sorting(v):
        u = np.sort(v)[::-1]
        partial = np.cumsum(u) - 1.0
        rho = np.sum(u - partial / np.arange(1, len(v) + 1) > 0)
        return np.maximum(v - partial[rho - 1] / rho, 0.0)

    rng = np.random.default_rng(3)
    for n in (1, 2, 4, 16, 40):
        for trial in range(60):
            v = rng.normal(size=n) * (0.01, 1.0, 10.0)[trial % 3]
            if trial % 4 == 0:
                v[: n // 2] = v[0]  # ties
            projected = np.asarray(att.project_to_simplex(jnp.asarray(v)))
            np.testing.assert_allclose(projected, by_sorting(v), rtol=0, atol=1e-12)
            assert np.all(projected >= 0) and abs(projected.sum() - 1.0) < 1e-12


def test_min_norm_weights_find_the_nearest_hull_point():
    rng = np.random.default_rng(1)
    for _ in range(20):
        vectors = rng.normal(size=(4, 3))
        vectors /= np.linalg.norm(vectors, axis=1, keepdims=True)
        weights = np.asarray(att.min_norm_weights(jnp.asarray(vectors), iterations=400))
        assert np.all(weights >= -1e-12) and abs(weights.sum() - 1) < 1e-9
        best = np.linalg.norm(weights @ vectors)
        samples = rng.dirichlet(np.ones(4), size=20000)
        assert best <= np.linalg.norm(samples @ vectors, axis=1).min() + 1e-4
    opposed = jnp.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    weights = att.min_norm_weights(opposed, iterations=400)
    assert float(jnp.linalg.norm(weights @ opposed)) < 1e-6


def test_opposition_bias_is_capped_and_vanishes_when_normals_balance():
    for opposition in ("force", "wrench"):
        config = dataclasses.replace(Config().planner, opposition=opposition)
        parallel = jnp.array([[0.0, 0, 1], [0.0, 0.1, 0.995], [0.1, 0, 0.995]])
        points = jnp.array([[0.0, 0, 0.05], [0.0, 0.01, 0.05], [0.01, 0, 0.05]])
        bias, push = att.opposition_bias(points, parallel / jnp.linalg.norm(parallel, axis=1, keepdims=True),
                                         jnp.zeros(3), 0.05, config)
        cap = 0.5 * np.sin(np.deg2rad(config.normal_tol_deg))
        assert float(jnp.max(jnp.linalg.norm(bias, axis=1))) <= cap + 1e-12
        assert float(jnp.max(jnp.linalg.norm(push, axis=1))) <= 0.25 * config.position_tol + 1e-12
        assert float(jnp.min(bias[:, 2])) < 0  # every attractor is turned away from the shared normal
        # three contacts on a sphere's equator, normals through the centre: forces and torques balance
        balanced = jnp.array([[1.0, 0, 0], [-0.5, 0.866, 0], [-0.5, -0.866, 0]])
        bias, push = att.opposition_bias(0.05 * balanced, balanced, jnp.zeros(3), 0.05, config)
        assert float(jnp.max(jnp.abs(bias))) < 1e-3 and float(jnp.max(jnp.abs(push))) < 1e-6


def test_wrench_opposition_slides_a_couple_into_line():
    """Two opposed contacts offset sideways balance their forces but not their torque (a couple):
    "force" sees nothing to do, "wrench" slides both toward the common line and |m| falls."""
    normals = jnp.array([[-1.0, 0, 0], [1.0, 0, 0]])
    points = jnp.array([[-0.05, 0.02, 0.0], [0.05, -0.02, 0.0]])
    centre, length = jnp.zeros(3), 0.05
    force = dataclasses.replace(Config().planner, opposition="force")
    bias, push = att.opposition_bias(points, normals, centre, length, force)
    assert float(jnp.max(jnp.abs(bias))) < 1e-6 and float(jnp.max(jnp.abs(push))) == 0.0
    frictionless = dataclasses.replace(Config().planner, opposition="wrench", opposition_friction=0.0)
    bias, push = att.opposition_bias(points, normals, centre, length, frictionless)
    assert float(push[0, 1]) < 0 < float(push[1, 1])  # toward y = 0
    np.testing.assert_allclose(np.asarray(push)[:, [0, 2]], 0.0, atol=1e-12)  # along the faces only

    def gap(p):
        vectors = att.opposition_vectors(p, normals, centre, length, frictionless)
        return float(jnp.linalg.norm(att.min_norm_weights(vectors, 400, accelerated=True) @ vectors))

    assert gap(points + push) < gap(points) - 1e-4


def test_friction_cone_opposition_is_zero_exactly_in_force_closure():
    """With friction the hull of the planning cones' wrenches holds the origin iff the contacts are in
    force closure at that friction (the quality's epsilon > 0): then nothing moves."""
    config = dataclasses.replace(Config().planner, opposition="wrench")
    ring = jnp.array([[1.0, 0, 0], [-0.5, 0.866, 0], [-0.5, -0.866, 0]])
    tilted = jnp.array([[0.0, 0, 1], [0.0, 0.1, 0.995], [0.1, 0, 0.995]])
    for normals, closed in ((ring, True), (tilted / jnp.linalg.norm(tilted, axis=1, keepdims=True), False)):
        points = 0.05 * ring if closed else 0.05 * ring + jnp.array([0, 0, 0.05])
        bias, slide = att.opposition_bias(points, normals, jnp.zeros(3), 0.05, config)
        vectors = att.opposition_vectors(points, normals, jnp.zeros(3), 0.05, config)
        gap = float(jnp.linalg.norm(att.min_norm_weights(vectors, accelerated=True) @ vectors))
        epsilon = float(epsilon_batch(points[None], -normals[None], jnp.zeros(3), 0.05, dataclasses.replace(
            Config().quality, friction=config.opposition_friction, num_edges=4))[0])
        assert (epsilon > 0) == closed
        if closed:
            assert gap < 1e-3 and float(jnp.max(jnp.abs(slide))) < 1e-5 and float(jnp.max(jnp.abs(bias))) < 1e-3
        else:
            assert gap > 0.1 and float(jnp.min(bias[:, 2])) < -1e-3  # turned away from the shared normal


def test_wrench_opposition_plans_force_closure_grasps_of_a_sphere():
    """The ``opposition = "wrench"`` path through the jitted, vmapped loop: finite, and its converged
    grasps (the slide has stopped) are in force closure."""
    config = apply_overrides(Config(), poses=4, attempts=1, max_steps=400)
    config = dataclasses.replace(config, planner=dataclasses.replace(config.planner, opposition="wrench"))
    result = run_sweep("dora", "sphere", config, progress=False).result
    assert np.all(np.isfinite(result.contact_points)) and result.converged.any()
    assert np.all(result.force_closure[result.converged & result.collision_free])


def test_spacing_push_separates_close_attractors_only():
    attractors = jnp.array([[0.0, 0, 0], [0.01, 0, 0], [0.1, 0, 0]])
    push = np.asarray(att.spacing_push(attractors, 0.03))
    np.testing.assert_allclose(push[0], [-0.02, 0, 0], atol=1e-12)
    np.testing.assert_allclose(push[1], [0.02, 0, 0], atol=1e-12)
    np.testing.assert_allclose(push[2], 0.0, atol=1e-12)


def _first_tip_at_centre(problem, fitted, far=0.5):
    """The palm pose (palm_pos, identity) far from the sphere, and the one that puts the first
    finger's tip (at q*) at the sphere's centre."""
    from hands.kinematics import fingertip_frames

    hand = problem.hand
    centre = np.asarray(fitted.model.centre)
    palm_far = centre - np.asarray(hand.approach_axis) * far
    tips, _ = fingertip_frames(hand, jnp.asarray(palm_far), jnp.eye(3, dtype=jnp.float64), hand.q_star)
    return palm_far, palm_far + centre - np.asarray(tips[0])


def test_follow_push_moves_only_blocked_lagging_attractors():
    tips = jnp.array([[0.0, 0, 0], [0.02, 0, 0], [0.0, 0.03, 0]])
    attractors = jnp.array([[0.0, 0, 0.01], [0.0, 0, 0], [0.0, 0, 0]])
    push = np.asarray(att.follow_push(tips, attractors, jnp.array([True, True, False]), jnp.array([True, True, True])))
    np.testing.assert_allclose(push, [[0, 0, -0.01], [0.02, 0, 0], [0, 0, 0]], atol=1e-12)
    still = att.follow_push(tips, attractors, jnp.array([True, True, True]), jnp.array([False, False, False]))
    np.testing.assert_allclose(np.asarray(still), 0.0, atol=0)


def test_a_finger_is_blocked_exactly_when_one_of_its_bodies_is_too_close(sphere_problem):
    """ClearanceRows.finger_blocked: all False with the hand far from the sphere; with the first
    finger's tip at the sphere's centre, True for exactly the fingers that own a body row of positive
    violation (body -> finger from the MuJoCo tree), the first finger among them."""
    from hands.kinematics import body_fingers
    from planners.clearance import clearance_layout

    problem, fitted = sphere_problem
    hand, config = problem.hand, Config().planner

    def rows_at(palm_pos):
        state = _state_at(problem, palm_pos, np.eye(3))
        return clearance_rows(hand, problem.clearance_points, problem.spheres, problem.gpis,
                              state.palm_pos, state.palm_rot, state.q, config)

    far, inside = _first_tip_at_centre(problem, fitted)
    assert not np.any(np.asarray(rows_at(far).finger_blocked))
    rows = rows_at(inside)
    layout = clearance_layout(hand, problem.clearance_points, problem.spheres)
    owner = body_fingers(hand)[layout.group_body]
    violating = np.asarray(rows.object_violation) > 0
    expected = [bool(np.any(violating[owner == k])) for k in range(len(hand.finger_names))]
    assert list(np.asarray(rows.finger_blocked)) == expected and expected[0]


def test_a_blocked_finger_s_attractor_gives_way_toward_its_tip(sphere_problem):
    """One plan_step with k_follow against k_follow = 0 (the attractor step unclipped): the
    attractors differ by k_follow times the tangential part of (tip - attractor), for the blocked,
    lagging fingers only."""
    from gpis_jax import gpis as gp

    problem, fitted = sphere_problem
    hand = problem.hand
    state = _state_at(problem, _first_tip_at_centre(problem, fitted)[1], np.eye(3))
    base = dataclasses.replace(Config().planner, k_follow=0.0, max_attractor_step=1.0)
    follow = dataclasses.replace(base, k_follow=0.05)
    off, info = plan_step(state, problem, base)
    on, _ = plan_step(state, problem, follow)
    rows = clearance_rows(hand, problem.clearance_points, problem.spheres, problem.gpis,
                          state.palm_pos, state.palm_rot, state.q, follow)
    blocked = np.asarray(rows.finger_blocked) & (np.asarray(info.position_error) > follow.position_tol)
    assert blocked.any() and not blocked.all()
    for k in range(len(hand.finger_names)):
        normal = np.asarray(gp.surface_derivatives(problem.gpis, state.attractors[k]).normal)
        lag = np.asarray(info.tip_pos[k] - state.attractors[k])
        expected = 0.05 * (lag - normal * (normal @ lag)) if blocked[k] else np.zeros(3)
        np.testing.assert_allclose(np.asarray(on.attractors[k] - off.attractors[k]), expected, atol=1e-9)


def test_coplanar_contacts_are_not_force_closure_and_a_symmetric_sphere_grasp_is():
    centre = jnp.zeros(3)
    face = jnp.array([[[0.01, 0.0, 0.03], [-0.01, 0.01, 0.03], [0.0, -0.01, 0.03]]])  # three on the top face
    face_normals = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), face.shape)
    assert float(epsilon_batch(face, face_normals, centre, 0.05)[0]) == 0.0
    angles = 2 * np.pi * np.arange(3) / 3
    points = 0.04 * np.stack([np.cos(angles), np.sin(angles), np.zeros(3)], 1)[None]
    assert float(epsilon_batch(jnp.asarray(points), -jnp.asarray(points) / 0.04, centre, 0.04)[0]) > 0.05


@pytest.mark.slow
@pytest.mark.parametrize("config_name", ["improved", "paper"])
def test_levels_are_consistent_on_a_small_sweep(config_name):
    config = Config() if config_name == "improved" else PAPER
    sweep = run_sweep("dora", "sphere", apply_overrides(config, poses=9, max_steps=300), progress=False)
    result, summary = sweep.result, sweep.summary
    for level in LEVELS:
        assert getattr(result, level).dtype == bool
    np.testing.assert_array_equal(result.feasible, result.on_surface & result.collision_free
                                  & result.self_collision_free & result.force_closure)
    np.testing.assert_array_equal(result.force_closure, result.quality > 0)
    np.testing.assert_array_equal(result.collision_free, result.penetration < Config().evaluation.penetration_tol)
    assert summary["penetration_source"] == summary["contact_source"] == "mesh"
    tolerance = config.planner.position_tol + config.planner.surface_tol
    assert np.all(np.abs(result.contact_distance[result.on_surface]) <= tolerance)  # fingertips on the mesh
    assert summary["feasible_rate"] == pytest.approx(result.feasible.mean())
    assert result.converged.any(), "the sphere should be graspable from some of 9 poses"
    assert np.all(result.on_surface[result.converged]), "a converged plan has its fingertips on the surface"
    attempts = config.grid.attempts
    assert result.attempt_feasible.shape == (9, attempts) and summary["attempts"] == attempts
    np.testing.assert_array_equal(result.feasible, result.attempt_feasible.any(axis=1))  # a point: any attempt
    assert np.all((result.attempt >= 0) & (result.attempt < attempts))
    assert np.all(result.attempt_feasible[np.arange(9), result.attempt] == result.feasible)  # the kept one is feasible
    planned = result.attempt_planned
    assert planned.shape == (9, attempts) and planned[:, 0].all()
    assert summary["timing"]["rows_planned"] == planned.sum() == sum(summary["points_planned_by_attempt"])
    assert np.all(planned[np.arange(9), result.attempt]), "the kept attempt ran"
    assert not np.any(result.attempt_feasible & ~planned), "an attempt that did not run is not feasible"
    if summary["timing"]["retry"] == "failed":  # attempt k runs where attempts 0..k-1 found no feasible converged grasp
        earlier = np.logical_or.accumulate(result.attempt_feasible, axis=1)[:, :-1]
        assert np.all(planned[:, 1:] | earlier), "a point without a feasible attempt yet plans the next one"
        after = np.arange(attempts)[None, :] > result.attempt[:, None]
        done = result.feasible & result.converged  # keep = "converged": found, so no later attempt ran
        assert not np.any(planned[done] & after[done])
        assert config.grid.keep == "converged"
    assert summary["feasible_rate_within_attempts"][-1] == pytest.approx(summary["feasible_rate"])


def test_best_attempt_is_the_feasible_one_of_largest_quality_else_the_first_converged():
    # 2 attempts x 4 grid points, attempt-major: rows 0-3 attempt 0, rows 4-7 attempt 1
    feasible = [False, True, False, False, True, True, False, False]
    converged = [True, True, False, False, True, True, True, False]
    quality = [0.0, 0.2, 0.0, 0.0, 0.1, 0.3, 0.0, 0.0]
    kept = best_attempts(made_result(feasible, converged, quality), 2)
    # point 0: only attempt 1 feasible; 1: both, attempt 1 of larger epsilon; 2: neither, attempt 1
    # converged; 3: nothing, attempt 0
    np.testing.assert_array_equal(kept.attempt, [1, 1, 1, 0])
    np.testing.assert_array_equal(kept.palm_pos[:, 0], [4, 5, 6, 3])  # every field from the kept row
    np.testing.assert_array_equal(kept.feasible, [True, True, False, False])
    np.testing.assert_array_equal(kept.converged, [True, True, True, False])
    np.testing.assert_array_equal(kept.attempt_feasible, [[False, True], [True, True], [False, False], [False, False]])
    rates = result_rates(kept)
    assert rates["feasible_rate"] == 0.5 and rates["feasible_rate_by_attempt"] == [0.25, 0.5]
    assert rates["attempts"] == 2 and rates["kept_attempt_counts"] == [1, 3]
    assert rates["feasible_rate_within_attempts"] == [0.25, 0.5] and rates["points_planned_by_attempt"] == [4, 4]
    assert best_attempts(made_result(feasible, converged, quality), 1).palm_pos.shape == (8, 3)  # one attempt: as is
    with pytest.raises(ValueError, match="3 attempts"):
        best_attempts(made_result(feasible, converged, quality), 3)


def test_the_converged_rule_prefers_a_converged_feasible_attempt_to_a_better_unconverged_one():
    # 3 attempts x 3 points. Point 0: attempt 0 feasible unconverged (0.3), attempt 1 feasible converged
    # (0.1), attempt 2 feasible converged (0.2); point 1: feasible unconverged only (0.05 and 0.07);
    # point 2: none feasible, attempt 2 converged
    feasible = [True, True, False, True, True, False, True, False, False]
    converged = [False, False, False, True, False, False, True, False, True]
    quality = [0.3, 0.05, 0.0, 0.1, 0.07, 0.0, 0.2, 0.0, 0.0]
    by_converged = best_attempts(made_result(feasible, converged, quality), 3, keep="converged")
    np.testing.assert_array_equal(by_converged.attempt, [2, 1, 2])
    np.testing.assert_array_equal(by_converged.converged, [True, False, True])
    by_quality = best_attempts(made_result(feasible, converged, quality), 3, keep="quality")
    np.testing.assert_array_equal(by_quality.attempt, [0, 1, 2])
    np.testing.assert_array_equal(by_quality.feasible, by_converged.feasible)  # the same feasible set
    np.testing.assert_array_equal(by_quality.quality, [0.3, 0.07, 0.0])
    with pytest.raises(ValueError, match="rules: converged, quality"):
        best_attempts(made_result(feasible, converged, quality), 3, keep="best")
    with pytest.raises(ConfigError, match="keep must be 'converged' or 'quality'"):
        config_from_dict({"grid": {"keep": "best"}})


def test_an_attempt_that_did_not_plan_is_never_kept():
    # as above, but attempt 1 of points 1 and 2 never ran (retry = "failed"): their placeholder rows
    # claim feasible / converged and must be ignored
    feasible = [False, True, False, False, True, True, False, False]
    converged = [True, True, False, False, True, True, True, False]
    quality = [0.0, 0.2, 0.0, 0.0, 0.1, 0.9, 0.0, 0.0]
    planned = [True, True, True, True, True, False, False, True]
    kept = best_attempts(made_result(feasible, converged, quality), 2, planned)
    np.testing.assert_array_equal(kept.attempt, [1, 0, 0, 0])
    np.testing.assert_array_equal(kept.feasible, [True, True, False, False])
    np.testing.assert_array_equal(kept.attempt_planned, [[True, True], [True, False], [True, False], [True, True]])
    np.testing.assert_array_equal(kept.attempt_feasible, [[False, True], [True, False], [False, False], [False, False]])
    rates = result_rates(kept)
    assert rates["points_planned_by_attempt"] == [4, 2] and rates["feasible_rate_within_attempts"] == [0.25, 0.5]
    with pytest.raises(ValueError, match="attempt 0"):
        best_attempts(made_result(feasible, converged, quality), 2, [False] + planned[1:])


@pytest.mark.slow
def test_the_first_attempt_is_the_single_attempt_plan_in_float64():
    config = apply_overrides(Config(), poses=4, max_steps=200)
    single = run_sweep("dora", "sphere", config.replace(grid=dataclasses.replace(config.grid, attempts=1)),
                       dtype=jnp.float64, progress=False)
    double = run_sweep("dora", "sphere", config, dtype=jnp.float64, progress=False)
    np.testing.assert_array_equal(double.result.attempt_feasible[:, 0], single.result.feasible)
    assert np.all(double.result.feasible >= single.result.feasible)
    first = double.result.attempt == 0
    np.testing.assert_allclose(double.result.q[first], single.result.q[first], atol=1e-8)
    np.testing.assert_allclose(double.grid.palm_rot[first], single.grid.palm_rot[first])


@pytest.mark.slow
def test_palm_inside_the_object_is_never_feasible(sphere_problem):
    problem, fitted = sphere_problem
    config = apply_overrides(Config(), max_steps=150)
    centre = np.asarray(fitted.model.centre)
    palm_pos = np.stack([centre, centre + [0.01, 0, 0]])
    palm_rot = np.stack([np.eye(3), np.eye(3)])
    from planners.planner import plan

    states, _ = plan(problem, palm_pos, palm_rot, config.planner)
    result = summarize(problem, states, config)
    for k in range(2):
        # either the hand left the object, or the pose is not counted feasible
        assert (result.penetration[k] < config.evaluation.penetration_tol) or not result.feasible[k]
    assert not np.any(result.feasible & (result.penetration >= config.evaluation.penetration_tol))


def test_contacts_are_judged_on_the_mesh_when_there_is_one(sphere_problem):
    """A fingertip on the GPIS zero level but off the real surface touches nothing: with a mesh,
    ``on_surface`` and force closure are judged on the mesh. Judged on a mesh through the three
    fingertips (a hull with the tips as vertices), a start pose far from the sphere's GPIS is on the
    surface; the same mesh moved 2 cm is not, nor is the GPIS alone."""
    import trimesh

    from gpis_jax.mesh_distance import MeshDistance

    problem, fitted = sphere_problem
    config = Config()
    palm_pos = np.asarray(fitted.model.centre) - np.asarray(problem.hand.approach_axis) * 0.2
    states = jax.tree_util.tree_map(lambda x: x[None], _state_at(problem, palm_pos, np.eye(3)))
    tips = np.asarray(summarize(problem, states, config).contact_points[0])
    behind = tips.mean(0) + 0.03 * np.asarray(problem.hand.approach_axis)  # a fourth vertex behind the tips
    hull = trimesh.Trimesh(np.vstack([tips, behind])).convex_hull
    on_gpis = summarize(problem, states, config)
    on_hull = summarize(problem, states, config, mesh_distance=MeshDistance(hull))
    moved = summarize(problem, states, config, mesh_distance=MeshDistance(hull.copy().apply_translation([0.02, 0, 0])))
    assert not on_gpis.on_surface[0]
    assert on_hull.on_surface[0] and np.all(np.abs(on_hull.contact_distance[0]) < 1e-9)
    assert not moved.on_surface[0] and not moved.feasible[0]
    # the GPIS normals are what the planner saw; the contact_distance and epsilon come from the mesh
    np.testing.assert_array_equal(on_hull.contact_normals, on_gpis.contact_normals)


def test_object_points_inside_a_link_geom_make_a_pose_collide(sphere_problem):
    """A pose far from the sphere is collision-free; object points placed 2 cm inside the palm box
    (between its link sample points) make it collide, with penetration 2 cm; points outside do not."""
    problem, fitted = sphere_problem
    config = Config()
    hand = problem.hand
    palm_pos = np.asarray(fitted.model.centre) - np.asarray(hand.approach_axis) * 0.3
    states = jax.tree_util.tree_map(lambda x: x[None], _state_at(problem, palm_pos, np.eye(3)))
    import mujoco

    palm = mujoco.mj_name2id(hand.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "palm")
    front = hand.mj_model.geom_pos[palm][0] + hand.mj_model.geom_size[palm][0]
    inside = palm_pos + np.array([[front - 0.02, 0.011, 0.013]])
    clear = summarize(problem, states, config)
    poked = summarize(problem, states, config, object_points=inside)
    outside = summarize(problem, states, config, object_points=inside + [0.03, 0.0, 0.0])
    assert clear.collision_free[0] and outside.collision_free[0]
    assert not poked.collision_free[0] and not poked.feasible[0]
    assert poked.penetration[0] == pytest.approx(0.02, abs=1e-6)


def test_mesh_closest_points_and_normals_of_a_box():
    import trimesh

    from gpis_jax.mesh_distance import MeshDistance

    box = trimesh.creation.box(extents=[0.1, 0.06, 0.04])
    distance, nearest, normals = MeshDistance(box).closest(np.array([[0.08, 0.0, 0.0], [0.0, 0.0, 0.015], [0.0, 0.0, -0.05]]))
    np.testing.assert_allclose(distance, [0.03, -0.005, 0.03], atol=1e-12)
    np.testing.assert_allclose(nearest, [[0.05, 0.0, 0.0], [0.0, 0.0, 0.02], [0.0, 0.0, -0.02]], atol=1e-12)
    np.testing.assert_allclose(normals, [[1.0, 0, 0], [0, 0, 1.0], [0, 0, -1.0]], atol=1e-12)


def test_paper_toml_is_the_paper_method():
    from planners.config import paper_method

    assert PAPER == paper_method(Config())


@pytest.mark.parametrize("link", ["palm", "finger"])
def test_an_object_point_inside_a_link_geom_pushes_the_link_off(sphere_problem, link):
    """The object-side candidates (planners/clearance.py). "palm": an object point 2 cm inside the Dora
    palm box, between its clearance points (no link point near it), palm in the world frame; "finger":
    a point inside a finger link's geom (a body turned against the palm), the palm turned arbitrarily.
    The row gets active with the violation link_clearance - s (s: the point's signed distance to the
    geom; -2 cm for the palm); the row is the derivative of the point's smallest signed distance to the
    link geoms along U (finite differences of the integrated pose, float64); and the clearance task
    alone (alpha = beta = 0) pushes the link off. Without object points nothing acts."""
    from hands.geom_depth import geom_clearance, link_geoms
    from hands.kinematics import forward
    from hands.se3 import integrate_palm_pose

    base, _ = sphere_problem
    hand = base.hand
    model = hand.mj_model
    geoms = link_geoms(hand)
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "palm")
    palm_pos = np.array([0.6, 0.0, 0.0])  # far from the sphere: the GPIS rows are idle
    if link == "palm":
        palm_rot = np.eye(3)
        front = model.geom_pos[palm][0] + model.geom_size[palm][0]
        local = np.array([front - 0.02, 0.011, 0.013])  # palm frame
    else:
        palm_rot = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
        palm_rot *= np.linalg.det(palm_rot)
        finger = next(g for g in geoms.geom if model.geom_bodyid[g] != model.geom_bodyid[palm])
        data = forward(hand, _state_at(base, palm_pos, palm_rot).q)
        assert not np.allclose(np.asarray(data.xmat[model.geom_bodyid[finger]]), np.eye(3), atol=1e-3)
        local = np.asarray(data.geom_xpos[finger]) + np.asarray(data.geom_xmat[finger]) @ (0.3 * model.geom_size[finger])
    point = palm_pos + palm_rot @ local
    problem = base._replace(object_points=jnp.asarray(point[None]))
    config = dataclasses.replace(Config().planner, alpha=0.0, beta=0.0)
    state = _state_at(problem, palm_pos, palm_rot)
    idle = clearance_rows(hand, problem.clearance_points, problem.spheres, problem.gpis, state.palm_pos, state.palm_rot,
                          state.q, config)
    assert float(jnp.max(idle.object_violation)) < 0.0  # the link points alone see nothing

    def distance(u):  # the point's smallest signed distance to the link geoms, the pose moved by U = u
        pos, rot = integrate_palm_pose(jnp.asarray(palm_pos), jnp.asarray(palm_rot), u[:6])
        return jnp.min(geom_clearance(geoms, forward(hand, state.q + u[6:]), (jnp.asarray(point[None]) - pos) @ rot).distance)

    rows = clearance_rows(hand, problem.clearance_points, problem.spheres, problem.gpis, state.palm_pos, state.palm_rot,
                          state.q, config, problem.object_points)
    depth = float(distance(jnp.zeros(6 + hand.dof)))
    assert depth < 0.0
    if link == "palm":
        assert depth == pytest.approx(-0.02, abs=1e-9)
    assert float(jnp.max(rows.object_violation)) == pytest.approx(config.link_clearance - depth, abs=1e-9)
    row = np.asarray(rows.jacobian[int(jnp.argmax(rows.object_violation))]) / config.clearance_weight
    direction = np.random.default_rng(0).normal(size=row.shape)
    h = 1e-6
    numeric = (distance(jnp.asarray(h * direction)) - distance(jnp.asarray(-h * direction))) / (2 * h)
    assert float(numeric) == pytest.approx(float(row @ direction), rel=1e-5, abs=1e-9)

    step = jax.jit(lambda s: plan_step(s, problem, config)[0])
    for _ in range(60):
        state = step(state)
    after = clearance_rows(hand, problem.clearance_points, problem.spheres, problem.gpis, state.palm_pos, state.palm_rot,
                           state.q, config, problem.object_points)
    assert float(jnp.max(after.object_violation)) < 0.001
