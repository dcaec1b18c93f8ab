"""The GPIS value lattice (gpis_jax/value_grid.py) and the clearance task's use of it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpis_jax import gpis as gp
from gpis_jax.errors import OptionError
from gpis_jax.objects import load_object, sample_surface
from gpis_jax.value_grid import grid_value, value_grid


@pytest.fixture(scope="module")
def teacan():
    """A 60-sample teacan GPIS (float64), its lattice, and points within -1..+2 cm of its surface."""
    with gp.float64_scope():
        samples = sample_surface(load_object("teacan"), count=60, seed=0)
        model, _ = gp.fit(samples.points, samples.normals)
        dense = sample_surface(load_object("teacan"), count=400, seed=1)
        depth = np.random.default_rng(0).uniform(-0.01, 0.02, len(dense.points))
        near = dense.points + depth[:, None] * dense.normals
        yield model, value_grid(model), near


def test_lattice_matches_the_exact_mean_near_the_surface(teacan):
    """Within 2 cm of the surface the interpolated l is the posterior mean's to well under a
    millimetre (in metres: l times p_max), and at the lattice's own nodes it is the mean itself."""
    model, grid, near = teacan
    with gp.float64_scope():
        exact = np.asarray(jax.vmap(lambda p: gp.value(model, p))(jnp.asarray(near)))
        looked_up = np.asarray(jax.vmap(lambda p: grid_value(grid, model, p))(jnp.asarray(near)))
        error_m = np.abs(looked_up - exact) * float(model.scale)
        assert np.max(error_m) < 5e-4 and np.median(error_m) < 1e-4, (np.max(error_m), np.median(error_m))
        node = np.asarray(grid.lower) + np.array([7, 20, 31]) * np.asarray(grid.spacing)
        node_world = node * float(model.scale) + np.asarray(model.centre)
        at_node = float(grid_value(grid, model, jnp.asarray(node_world)))
        np.testing.assert_allclose(at_node, float(grid.values[7, 20, 31]), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(at_node, float(gp.value(model, jnp.asarray(node_world))), rtol=1e-9, atol=1e-9)


def test_points_beyond_the_lattice_rank_farther_the_farther_they_are(teacan):
    model, grid, near = teacan
    with gp.float64_scope():
        direction = np.array([0.6, 0.0, 0.8])
        far = [np.asarray(model.centre) + d * direction for d in (0.3, 0.5, 1.0)]
        values = [float(grid_value(grid, model, jnp.asarray(p))) for p in far]
        inside = np.asarray(jax.vmap(lambda p: grid_value(grid, model, p))(jnp.asarray(near)))
        assert values[0] < values[1] < values[2]
        assert values[0] > np.max(inside)


def test_float32_lattice_is_finite_and_close():
    samples = sample_surface(load_object("banana"), count=60, seed=0)
    model, _ = gp.fit(samples.points, samples.normals)
    model32 = model.astype(jnp.float32)
    grid = value_grid(model32)
    assert grid.values.dtype == np.float32 and np.all(np.isfinite(grid.values))
    looked_up = np.asarray(jax.vmap(lambda p: grid_value(grid, model32, p))(jnp.asarray(samples.points, jnp.float32)))
    assert np.max(np.abs(looked_up) * float(model.scale)) < 1e-3  # the samples lie on the zero level


def test_resolution_below_two_is_an_option_error(teacan):
    model, _, _ = teacan
    with pytest.raises(OptionError, match="resolution"):
        value_grid(model, resolution=1)


def test_clearance_rows_rank_by_the_lattice_as_by_the_exact_mean():
    """The clearance rows built with the lattice (the planner's) pick, per body, a point whose
    violation is the exact ranking's to a fraction of a millimetre, on hands pushed into the object."""
    from hands.kinematics import load_hand
    from planners.clearance import clearance_rows
    from planners.config import PlannerConfig
    from planners.config import GridConfig
    from planners.grid import palm_grid
    from planners.planner import make_problem

    hand = load_hand("allegro")
    samples = sample_surface(load_object("mustard_bottle"), count=60, seed=0)
    model, _ = gp.fit(samples.points, samples.normals)
    problem = make_problem(hand, model, samples.points, jnp.float32)
    grid = palm_grid(hand, samples.points, np.asarray(problem.gpis.centre), GridConfig(num_azimuth=4, num_polar=4))
    config = PlannerConfig()
    centre = np.asarray(problem.gpis.centre)
    pos = jnp.asarray(centre + 0.55 * (np.asarray(grid.palm_pos) - centre), jnp.float32)  # pushed in: links inside
    rot = jnp.asarray(grid.palm_rot, jnp.float32)
    q = jnp.asarray(hand.q_star, jnp.float32)

    def violations(lattice):
        return jax.jit(jax.vmap(lambda p, r: clearance_rows(
            hand, problem.clearance_points, problem.spheres, problem.gpis, p, r, q, config,
            value_grid=lattice).object_violation))(pos, rot)

    exact, lattice = np.asarray(violations(None)), np.asarray(violations(problem.value_grid))
    close = exact > -0.01  # bodies within a centimetre of their required clearance, or inside it
    assert close.sum() >= 20 and (exact > 0).sum() >= 5
    assert np.max(np.abs(lattice - exact)[close]) < 5e-4, np.max(np.abs(lattice - exact)[close])
