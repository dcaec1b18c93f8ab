"""Where a plan starts (beyond the paper): the palm's up axis across the object's narrow side, and the
opposing finger's attractor on the far side of the object. The paper's grid is kept under ``up = "polar"``."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpis_jax import gpis as gp
from gpis_jax.pipeline import fit_object
from hands.kinematics import fingertip_frames, load_hand
from planners import attractors as att
from planners.config import Config, GridConfig, paper_method
from planners.grid import ISOTROPY_RATIO, attempt_rolls, attempt_starts, narrow_up, palm_grid
from planners.planner import initial_states, make_problem


@pytest.mark.parametrize("name, expected", [("dora", "middle"), ("allegro", "thumb"), ("leap", "thumb")])
def test_the_opposing_finger_is_the_thumb(name, expected):
    hand = load_hand(name)
    _, pad_normals = jax.jit(fingertip_frames)(hand, jnp.zeros(3), jnp.eye(3), jnp.asarray(hand.q_star))
    k = int(att.opposing_finger(pad_normals))
    others = np.delete(np.asarray(pad_normals), k, axis=0).mean(axis=0)
    # the chosen pad faces the others' (what the rule is): the thumb; on the Dora-like hand the single
    # finger ("middle") facing the left and right pair
    assert float(np.asarray(pad_normals)[k] @ others) < 0
    assert hand.finger_names[k] == expected


def test_opposed_start_puts_the_thumb_attractor_on_the_far_side_of_a_sphere():
    hand = load_hand("allegro")
    fitted = fit_object("sphere")
    problem = make_problem(hand, fitted.model, fitted.samples.points, jnp.float64)
    grid = palm_grid(hand, fitted.samples.points, np.asarray(fitted.model.centre), GridConfig(num_azimuth=3, num_polar=3))
    config = Config().planner
    opposed = initial_states(problem, grid.palm_pos, grid.palm_rot, config)
    pad = initial_states(problem, grid.palm_pos, grid.palm_rot, dataclasses.replace(config, attractor_init="pad_normal"))
    normal = jax.vmap(jax.vmap(lambda p: gp.surface(problem.gpis, p)[1]))
    thumb = [i for i, f in enumerate(hand.finger_names) if "th" in f.lower()][0]
    for states in (opposed, pad):
        assert np.all(np.abs(jax.vmap(jax.vmap(lambda p: gp.signed_distance(problem.gpis, p)))(states.attractors)) < 2e-3)
    n_opposed, n_pad = np.asarray(normal(opposed.attractors)), np.asarray(normal(pad.attractors))
    others = np.delete(n_opposed, thumb, axis=1).mean(axis=1)
    others /= np.linalg.norm(others, axis=1, keepdims=True)
    cosine = np.sum(n_opposed[:, thumb] * others, axis=1)
    assert np.all(cosine < -0.95)  # antipodal to the fingers' mean normal on a sphere
    np.testing.assert_allclose(np.delete(n_opposed, thumb, axis=1), np.delete(n_pad, thumb, axis=1))  # others unchanged


def test_narrow_up_crosses_the_long_side_and_keeps_e_phi_where_isotropic():
    rng = np.random.default_rng(0)
    long_box = rng.uniform(-1, 1, (4000, 3)) * np.array([0.02, 0.03, 0.10])  # long along z, thin along x
    direction = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])  # seen from the side, and from above
    polar_up = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    up = narrow_up(long_box, np.zeros(3), direction, polar_up)
    np.testing.assert_allclose(np.abs(up[0]), [1.0, 0.0, 0.0], atol=0.05)  # fingers close across x, not along z
    np.testing.assert_allclose(np.abs(up[1]), [1.0, 0.0, 0.0], atol=0.05)  # from above: x is the narrow side
    assert up[0] @ polar_up[0] >= 0 or abs(up[0] @ polar_up[0]) < 1e-9  # signed toward e_phi
    ball = rng.normal(size=(20000, 3))
    ball /= np.linalg.norm(ball, axis=1, keepdims=True)
    assert ISOTROPY_RATIO > 1
    np.testing.assert_allclose(narrow_up(ball, np.zeros(3), direction, polar_up), polar_up)


def test_paper_grid_is_the_polar_grid_and_narrow_only_turns_about_the_approach_axis():
    hand = load_hand("dora")
    fitted = fit_object("mustard_bottle")
    points, centre = fitted.samples.points, np.asarray(fitted.model.centre)
    small = GridConfig(num_azimuth=4, num_polar=3)
    assert paper_method(Config()).grid.up == "polar"
    polar = palm_grid(hand, points, centre, dataclasses.replace(small, up="polar"))
    narrow = palm_grid(hand, points, centre, dataclasses.replace(small, up="narrow"))
    np.testing.assert_allclose(polar.palm_pos, narrow.palm_pos)  # same positions and distances
    approach = np.asarray(hand.approach_axis)
    np.testing.assert_allclose(polar.palm_rot @ approach, narrow.palm_rot @ approach, atol=1e-6)  # same approach
    turned = np.abs(np.einsum("bi,bi->b", polar.palm_rot @ np.asarray(hand.up_axis), narrow.palm_rot @ np.asarray(hand.up_axis)))
    assert np.any(turned < 0.5)  # the bottle is long: some side views turn the fingers across it


def test_attempt_rolls_are_even_turns_spread_first():
    np.testing.assert_allclose(np.degrees(attempt_rolls(8)), [0, 180, 90, 270, 45, 225, 135, 315])
    np.testing.assert_allclose(np.degrees(attempt_rolls(4)), [0, 180, 90, 270])
    for attempts in (1, 2, 3, 5, 6, 8):
        rolls = attempt_rolls(attempts)
        np.testing.assert_allclose(np.sort(rolls), 2 * np.pi * np.arange(attempts) / attempts)  # each even turn once
        assert rolls[0] == 0.0


@pytest.mark.parametrize("attempts", [2, 4])
def test_attempts_turn_the_palm_about_its_approach_axis(attempts):
    hand = load_hand("allegro")
    fitted = fit_object("teacan")
    grid = palm_grid(hand, fitted.samples.points, np.asarray(fitted.model.centre), GridConfig(num_azimuth=3, num_polar=3))
    starts = attempt_starts(hand, grid, attempts)
    points = len(grid.palm_pos)
    assert starts.palm_rot.shape == (attempts * points, 3, 3)
    approach, up = np.asarray(hand.approach_axis), np.asarray(hand.up_axis)
    for k in range(attempts):
        rows = slice(k * points, (k + 1) * points)
        np.testing.assert_allclose(starts.palm_pos[rows], grid.palm_pos)  # the same place, the same reach
        np.testing.assert_allclose(starts.palm_rot[rows] @ approach, grid.palm_rot @ approach, atol=1e-6)
        cosine = np.einsum("bi,bi->b", starts.palm_rot[rows] @ up, grid.palm_rot @ up)
        np.testing.assert_allclose(cosine, np.cos(attempt_rolls(attempts)[k]), atol=1e-6)  # turned by roll k
        np.testing.assert_allclose(np.einsum("bij,bkj->bik", starts.palm_rot[rows], starts.palm_rot[rows]),
                                   np.broadcast_to(np.eye(3), (points, 3, 3)), atol=1e-6)
    assert attempt_starts(hand, grid, 1) is grid
