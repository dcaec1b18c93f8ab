"""Object points inside the hand's link geoms (hands/geom_depth.py), and the judge that uses them."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hands.geom_depth import geom_signed_distance, link_geoms, points_depth
from hands.kinematics import link_points, load_hand

G = mujoco.mjtGeom


@pytest.mark.parametrize("kind, size, point, expected", [
    (G.mjGEOM_BOX, (0.02, 0.03, 0.04), (0.0, 0.0, 0.0), -0.02),  # centre: the nearest face
    (G.mjGEOM_BOX, (0.02, 0.03, 0.04), (0.05, 0.0, 0.0), 0.03),
    (G.mjGEOM_BOX, (0.02, 0.03, 0.04), (0.05, 0.07, 0.0), 0.05),  # off a corner edge: 3-4-5
    (G.mjGEOM_CAPSULE, (0.01, 0.03, 0.0), (0.0, 0.0, 0.05), 0.01),  # beyond the cap
    (G.mjGEOM_CAPSULE, (0.01, 0.03, 0.0), (0.004, 0.0, 0.02), -0.006),
    (G.mjGEOM_SPHERE, (0.02, 0.0, 0.0), (0.0, 0.03, 0.04), 0.03),
    (G.mjGEOM_CYLINDER, (0.02, 0.03, 0.0), (0.0, 0.0, 0.0), -0.02),
    (G.mjGEOM_CYLINDER, (0.02, 0.03, 0.0), (0.05, 0.0, 0.07), 0.05),
    (G.mjGEOM_ELLIPSOID, (0.02, 0.03, 0.04), (0.0, 0.0, 0.08), 0.02),  # radial scaling x the smallest radius
    (G.mjGEOM_ELLIPSOID, (0.02, 0.03, 0.04), (0.0, 0.0, 0.0), -0.02),
])
def test_signed_distances_of_the_geom_kinds(kind, size, point, expected):
    value = jax.jit(lambda p: geom_signed_distance(int(kind), jnp.asarray(size, jnp.float64), p))(jnp.asarray([point], jnp.float64))
    np.testing.assert_allclose(np.asarray(value), [expected], atol=1e-12)


def test_a_point_between_the_palm_sample_points_is_seen():
    """A point 2 cm inside the Dora palm box's front face, midway between its link sample points:
    no link point is near it (the 64 points of the box are about 4 cm apart), yet its depth is 2 cm;
    a point 1 cm in front of the face is not inside; the fingertip geoms are left out."""
    hand = load_hand("dora")
    model = hand.mj_model
    geoms = link_geoms(hand)
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "palm")
    assert palm in geoms.geom
    tip_bodies = {int(model.body_weldid[b]) for b in hand.tip_body_ids}
    assert all(int(model.body_weldid[model.geom_bodyid[g]]) not in tip_bodies for g in geoms.geom)
    half, centre = model.geom_size[palm], model.geom_pos[palm]  # palm frame = palm body frame (identity)
    front = centre[0] + half[0]
    q = np.asarray(hand.q_star, float)
    inside = np.array([[front - 0.02, 0.011, 0.013]])
    outside = np.array([[front + 0.01, 0.011, 0.013]])
    nearest = np.linalg.norm(np.asarray(link_points(hand, np.zeros(3), np.eye(3), q)) - inside, axis=1).min()
    assert nearest > 0.015  # the hand-side check (link points inside the object) cannot see this point
    depth_in = float(points_depth(hand, geoms, np.zeros(3), np.eye(3), q, inside))
    depth_out = float(points_depth(hand, geoms, np.zeros(3), np.eye(3), q, outside))
    assert depth_in == pytest.approx(0.02, abs=1e-5) and depth_out == 0.0
    # the same palm moved and turned in the world: the same depth
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    pos = np.array([0.1, -0.2, 0.3])
    moved = pos + inside @ rot.T
    assert float(points_depth(hand, geoms, pos, rot, q, moved)) == pytest.approx(0.02, abs=1e-5)


@pytest.mark.parametrize("kind, size", [(G.mjGEOM_BOX, (0.02, 0.03, 0.04)), (G.mjGEOM_CAPSULE, (0.01, 0.03, 0.0)),
                                        (G.mjGEOM_CYLINDER, (0.02, 0.03, 0.0)), (G.mjGEOM_SPHERE, (0.02, 0.0, 0.0))])
def test_geom_clearance_picks_the_nearest_point_and_its_escape_direction(kind, size):
    """geom_clearance (the planner's object-side rows): the nearest point, and a unit direction that
    is the central finite difference of the signed distance there (float64), finite at the centre."""
    from hands.geom_depth import GeomClearance, LinkGeoms, geom_clearance

    class Placed:  # a geom at the palm origin, turned: what hands.kinematics.forward gives
        geom_xpos = jnp.asarray([[0.01, -0.02, 0.03]])
        geom_xmat = jnp.asarray([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])

    geoms = LinkGeoms((0,), (int(kind),), np.asarray([size], float))
    rng = np.random.default_rng(3)
    points = jnp.asarray(np.concatenate([rng.normal(0.0, 0.04, (40, 3)) + Placed.geom_xpos, Placed.geom_xpos + 0.003]))
    found = jax.jit(lambda p: geom_clearance(geoms, Placed, p))(points)
    assert isinstance(found, GeomClearance)

    def distance(p):
        local = (p - Placed.geom_xpos[0]) @ Placed.geom_xmat[0]
        return geom_signed_distance(int(kind), jnp.asarray(size, jnp.float64), local)

    every = distance(points)
    assert int(found.point[0]) == int(np.argmin(np.asarray(every)))
    assert float(found.distance[0]) == pytest.approx(float(every.min()), abs=1e-15)
    nearest, h = points[int(found.point[0])], 1e-6
    numeric = np.array([(distance(nearest[None] + h * e)[0] - distance(nearest[None] - h * e)[0]) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(np.asarray(found.direction_palm[0]), numeric, atol=1e-6)
    assert np.linalg.norm(numeric) == pytest.approx(1.0, abs=1e-6)
    at_centre = geom_clearance(geoms, Placed, Placed.geom_xpos)
    assert np.all(np.isfinite(np.asarray(at_centre.direction_palm)))


def test_geom_clearance_of_mixed_kinds_equals_each_geom_alone():
    """geom_clearance measures the geoms of one kind together and puts them back in order: each geom's
    distance, nearest point and outward direction equal those measured for it alone (float64)."""
    from types import SimpleNamespace

    from hands.geom_depth import LinkGeoms, geom_clearance

    rng = np.random.default_rng(3)
    kinds = (G.mjGEOM_CAPSULE, G.mjGEOM_BOX, G.mjGEOM_SPHERE, G.mjGEOM_BOX, G.mjGEOM_ELLIPSOID, G.mjGEOM_CYLINDER,
             G.mjGEOM_CAPSULE)
    geoms = LinkGeoms(tuple(range(len(kinds))), tuple(int(k) for k in kinds), rng.uniform(0.01, 0.04, (len(kinds), 3)))
    rotations = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in kinds])
    data = SimpleNamespace(geom_xpos=jnp.asarray(rng.uniform(-0.05, 0.05, (len(kinds), 3))),
                           geom_xmat=jnp.asarray(rotations))
    points = jnp.asarray(rng.uniform(-0.08, 0.08, (200, 3)))
    together = geom_clearance(geoms, data, points)
    for k, kind in enumerate(kinds):
        alone = geom_clearance(LinkGeoms((k,), (int(kind),), geoms.size[k:k + 1]), data, points)
        np.testing.assert_allclose(np.asarray(together.distance[k]), np.asarray(alone.distance[0]), atol=1e-12)
        assert int(together.point[k]) == int(alone.point[0])
        np.testing.assert_allclose(np.asarray(together.direction_palm[k]), np.asarray(alone.direction_palm[0]), atol=1e-12)
        local = (np.asarray(points) - np.asarray(data.geom_xpos[k])) @ rotations[k]
        expected = np.asarray(geom_signed_distance(int(kind), jnp.asarray(geoms.size[k]), jnp.asarray(local)))
        assert int(together.point[k]) == int(np.argmin(expected))
        np.testing.assert_allclose(np.asarray(together.distance[k]), expected.min(), atol=1e-12)
