"""Tests of planners/quality.py: primitive wrenches, the Qhull epsilon and the JAX epsilon."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

if str(Path(__file__).resolve().parents[1]) not in sys.path:  # benchmarks/ is not an installed package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.grasps import random_grasps  # noqa: E402
from gpis_jax.errors import ConfigError, GraspInputError, PointCloudError  # noqa: E402
from planners.config import QualityConfig  # noqa: E402
from planners.quality import (  # noqa: E402
    EPSILON_JAX_ABS_TOL,
    EPSILON_JAX_REL_TOL,
    epsilon_batch,
    epsilon_jax,
    epsilon_qhull,
    friction_cone_edges,
    make_directions,
    primitive_wrenches,
    tangent_basis,
)

RADIUS = 0.05
CENTRE = np.array([0.1, -0.2, 0.3])
# Jitted entry points shared by the whole file (each new shape compiles once: keep shapes few).
_eps_jax = jax.jit(epsilon_jax, static_argnums=(5,))  # mu traced, num_edges static


def eps_jax(points, normals, centre, torque_scale, mu=0.6, num_edges=8):
    """epsilon_jax through one jitted signature (mu always passed, so it is traced, not baked in)."""
    return _eps_jax(points, normals, centre, torque_scale, mu, num_edges)


eps_jax_batch = jax.jit(jax.vmap(epsilon_jax, in_axes=(0, 0, 0, 0)))
eps_jax_value_and_grad = jax.jit(jax.value_and_grad(epsilon_jax, argnums=(0, 1)))


def on_sphere(directions, radius=RADIUS, centre=CENTRE):
    """Contacts at ``centre + radius * d`` with inward normals ``-d`` (d normalised), (n, 3) each."""
    d = np.asarray(directions, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    return centre + radius * d, -d


def both(points, normals, centre=CENTRE, torque_scale=RADIUS, **kwargs):
    return (
        epsilon_qhull(points, normals, centre, torque_scale, **kwargs),
        float(eps_jax(points, normals, centre, torque_scale, **kwargs)),
    )


EQUATOR = np.stack([np.cos(2 * np.pi * np.arange(3) / 3), np.sin(2 * np.pi * np.arange(3) / 3), np.zeros(3)], 1)
TETRAHEDRON = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])


# -------------------------------------------------------------------------------------------------
# Cones and wrenches
# -------------------------------------------------------------------------------------------------


def test_tangent_basis_is_a_right_handed_frame_for_any_normal():
    rng = np.random.default_rng(0)
    normals = np.concatenate(
        [rng.normal(size=(50, 3)), [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0], [1e-9, 0, -1], [0.3, 0.4, 0]]]
    )
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    t1, t2 = map(np.asarray, tangent_basis(normals))
    for a, b in [(t1, t2), (t1, normals), (t2, normals)]:
        np.testing.assert_allclose(np.sum(a * b, -1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(t1, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(t2, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(t1, t2), normals, atol=1e-12)
    # Finite derivatives at the branch (n_z = 0), at the south pole and at the zero vector.
    for n in ([0.6, 0.8, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0]):
        jac = jax.jacobian(lambda x: jnp.concatenate(tangent_basis(x)))(jnp.asarray(n))
        assert np.all(np.isfinite(np.asarray(jac)))


def test_primitive_wrenches_match_the_definition():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(3, 3))
    normals = rng.normal(size=(3, 3)) * 2.0  # not unit: normalised inside
    mu, edges, scale = 0.6, 8, 0.07
    wrenches = np.asarray(primitive_wrenches(points, normals, CENTRE, scale, mu=mu, num_edges=edges))
    assert wrenches.shape == (3 * edges, 6)
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    forces = wrenches[:, :3].reshape(3, edges, 3)
    normal_part = np.einsum("ijk,ik->ij", forces, unit)
    np.testing.assert_allclose(normal_part, 1.0, atol=1e-12)  # unit normal component per edge
    tangential = forces - normal_part[..., None] * unit[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(tangential, axis=-1), mu, atol=1e-12)
    # Edges are evenly spread: consecutive tangential parts turn by 2 pi / E.
    cos_turn = np.einsum("ijk,ijk->ij", tangential, np.roll(tangential, -1, axis=1)) / mu**2
    np.testing.assert_allclose(cos_turn, np.cos(2 * np.pi / edges), atol=1e-12)
    arms = np.repeat(points - CENTRE, edges, axis=0) / scale
    np.testing.assert_allclose(wrenches[:, 3:], np.cross(arms, wrenches[:, :3]), atol=1e-12)
    np.testing.assert_allclose(
        np.asarray(friction_cone_edges(normals, mu, edges)).reshape(-1, 3), wrenches[:, :3], atol=1e-15
    )


def test_zero_normal_contact_transmits_nothing():
    points, normals = on_sphere(TETRAHEDRON)
    normals[2] = 0.0
    wrenches = np.asarray(primitive_wrenches(points, normals, CENTRE, RADIUS))
    assert np.all(wrenches[16:24] == 0.0) and np.all(np.any(wrenches[:16] != 0.0, axis=1))


# -------------------------------------------------------------------------------------------------
# Analytic cases
# -------------------------------------------------------------------------------------------------


def test_two_antipodal_contacts_cannot_resist_torque_about_their_axis():
    for axis in ([0, 0, 1], [1, 2, -0.5]):
        axis = np.asarray(axis, float)
        points, normals = on_sphere([axis, -axis])
        assert both(points, normals) == (0.0, 0.0)
        # The primitive wrenches have no torque about the contact axis: rank 5 < 6.
        wrenches = np.asarray(primitive_wrenches(points, normals, CENTRE, RADIUS))
        np.testing.assert_allclose(wrenches[:, 3:] @ (axis / np.linalg.norm(axis)), 0.0, atol=1e-12)


def test_tetrahedral_grasp_beats_equatorial_three_finger_grasp():
    equator = both(*on_sphere(EQUATOR))
    tetrahedron = both(*on_sphere(TETRAHEDRON))
    assert equator[0] > 0.05 and tetrahedron[0] > equator[0] + 0.05
    np.testing.assert_allclose(equator[1], equator[0], atol=1e-9)
    np.testing.assert_allclose(tetrahedron[1], tetrahedron[0], atol=1e-9)


@pytest.mark.parametrize("directions", [EQUATOR, TETRAHEDRON])
def test_epsilon_increases_with_friction(directions):
    points, normals = on_sphere(directions)
    reference, jax_values = np.array([both(points, normals, mu=mu) for mu in (0.2, 0.4, 0.6, 0.8, 1.0)]).T
    assert np.all(np.diff(reference) > 1e-3)
    np.testing.assert_allclose(jax_values, reference, atol=1e-9)


def _free_sum_grasp(alpha, torque_scale=0.1, half_width=0.2):
    """12 frictionless contacts whose wrenches are (s e_a, +-alpha e_b), b = a + 1 (mod 3).

    Their hull is the free sum of three rectangles [-1, 1] x [-alpha, alpha] lying in orthogonal
    planes, whose largest inscribed ball about the origin has radius min(1, alpha) / sqrt(3).
    """
    points, normals = [], []
    for a in range(3):
        c = (a + 2) % 3
        for s in (1.0, -1.0):
            for sign in (1.0, -1.0):
                normal = np.zeros(3)
                normal[a] = s
                point = np.zeros(3)
                point[a] = -s * half_width
                point[c] = sign * alpha * torque_scale / s  # (p x s e_a) / L = sign * alpha * e_b
                points.append(point)
                normals.append(normal)
    return np.array(points), np.array(normals), np.zeros(3), torque_scale


@pytest.mark.parametrize("alpha", [0.5, 1.0, 2.0])
def test_closed_form_frictionless_free_sum(alpha):
    points, normals, centre, scale = _free_sum_grasp(alpha)
    wrenches = np.asarray(primitive_wrenches(points, normals, centre, scale, mu=0.0, num_edges=3))
    expected_rows = np.unique(np.abs(np.round(wrenches, 12)), axis=0)
    assert len(expected_rows) == 3  # |(F, T)| patterns: (1, alpha) in three orthogonal planes
    expected = min(1.0, alpha) / np.sqrt(3.0)
    reference, value = both(points, normals, centre, scale, mu=0.0, num_edges=3)
    np.testing.assert_allclose(reference, expected, rtol=1e-10)
    np.testing.assert_allclose(value, expected, rtol=1e-10)


def test_contacts_pushing_from_one_side_have_no_force_closure():
    rng = np.random.default_rng(2)
    for n in (3, 4):
        d = rng.normal(size=(n, 3))
        d[:, 2] = -np.abs(d[:, 2]) - 0.8  # all contacts below the equator: normals all point up
        points, normals = on_sphere(d)
        assert np.all(normals[:, 2] > 0)
        assert both(points, normals) == (0.0, 0.0)


def test_epsilon_is_invariant_to_contact_order_translation_and_scale():
    rng = np.random.default_rng(3)
    points, normals = on_sphere(TETRAHEDRON + 0.3 * rng.normal(size=(4, 3)))
    base = both(points, normals)
    assert base[0] > 0
    order = [2, 0, 3, 1]
    np.testing.assert_allclose(both(points[order], normals[order]), base, atol=1e-10)
    shift = np.array([0.5, -1.0, 2.0])
    np.testing.assert_allclose(both(points + shift, normals, CENTRE + shift), base, atol=1e-10)
    np.testing.assert_allclose(both(3.0 * points, normals, 3.0 * CENTRE, 3.0 * RADIUS), base, atol=1e-10)


def test_rotation_changes_epsilon_only_through_the_cone_linearisation():
    # The tangent basis is fixed in the world frame, so a rotated grasp gets its cone edges at other
    # phases. The 8-gon lies between the circles of radius mu cos(pi/8) and mu: a few per cent.
    rng = np.random.default_rng(3)
    points, normals = on_sphere(TETRAHEDRON + 0.3 * rng.normal(size=(4, 3)))
    rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    moved_points, moved_normals = (points - CENTRE) @ rotation.T + CENTRE, normals @ rotation.T
    for edges, rtol in ((8, 0.08), (24, 1e-2)):
        base = both(points, normals, num_edges=edges)
        moved = both(moved_points, moved_normals, num_edges=edges)
        np.testing.assert_allclose(moved, base, rtol=rtol)
        np.testing.assert_allclose(base[1], base[0], atol=1e-9)
        np.testing.assert_allclose(moved[1], moved[0], atol=1e-9)


# -------------------------------------------------------------------------------------------------
# Degenerate and invalid inputs
# -------------------------------------------------------------------------------------------------


def _degenerate_grasps():
    tet_points, tet_normals = on_sphere(TETRAHEDRON)
    one_zero = tet_normals.copy()
    one_zero[[1, 3]] = 0.0  # two working contacts left
    nan_points = tet_points.copy()
    nan_points[0, 1] = np.nan
    inf_normals = tet_normals.copy()
    inf_normals[2, 0] = np.inf
    return {
        "one contact": (tet_points[:1], tet_normals[:1]),
        "two contacts": (tet_points[:2], tet_normals[:2]),
        "coincident": (np.repeat(tet_points[:1], 4, 0), np.repeat(tet_normals[:1], 4, 0)),
        "coincident points, spread normals": (np.repeat(tet_points[:1], 4, 0), tet_normals),
        "two zero normals": (tet_points, one_zero),
        "all zero normals": (tet_points, np.zeros_like(tet_normals)),
        "nan point": (nan_points, tet_normals),
        "inf normal": (tet_points, inf_normals),
    }


@pytest.mark.parametrize("name", list(_degenerate_grasps()))
def test_degenerate_grasps_give_zero_without_nan(name):
    points, normals = _degenerate_grasps()[name]
    assert epsilon_qhull(points, normals, CENTRE, RADIUS) == 0.0
    assert float(eps_jax(points, normals, CENTRE, RADIUS)) == 0.0
    if len(points) == 4:  # gradients too (one compiled shape): zero, not NaN
        value, grads = eps_jax_value_and_grad(jnp.asarray(points), jnp.asarray(normals), CENTRE, RADIUS)
        assert float(value) == 0.0
        assert all(np.all(np.asarray(g) == 0.0) for g in grads)


def test_gradient_matches_finite_differences_of_qhull():
    # The perturbed tetrahedron's nearest facet holds all 8 edges of one cone (a degenerate vertex of
    # the polar polytope); the random grasps have simplicial nearest facets.
    tet = on_sphere(TETRAHEDRON + np.array([[0.1, 0, 0], [0, 0.2, 0], [0, 0, 0.1], [0.1, 0.1, 0]]))
    grasps = [(*tet, CENTRE, RADIUS)] + list(zip(*random_grasps(12, 4, seed=20)))
    grasps = [g for g in grasps if epsilon_qhull(*g) > 0][:4]
    assert len(grasps) == 4
    rng, step = np.random.default_rng(4), 1e-7
    for points, normals, centre, scale in grasps:
        _, grads = eps_jax_value_and_grad(jnp.asarray(points), jnp.asarray(normals), centre, scale)
        dp, dn = rng.normal(size=points.shape), rng.normal(size=normals.shape)
        plus = epsilon_qhull(points + step * dp, normals + step * dn, centre, scale)
        minus = epsilon_qhull(points - step * dp, normals - step * dn, centre, scale)
        directional = np.sum(np.asarray(grads[0]) * dp) + np.sum(np.asarray(grads[1]) * dn)
        np.testing.assert_allclose(directional, (plus - minus) / (2 * step), rtol=1e-4, atol=1e-6)


def test_invalid_arguments_raise_clear_errors():
    points, normals = on_sphere(TETRAHEDRON)
    for function in (epsilon_qhull, epsilon_jax):
        with pytest.raises(PointCloudError, match=r"shape \(n, 3\)"):
            function(points[None], normals[None], CENTRE, RADIUS)
        with pytest.raises(PointCloudError, match="inward_normals"):
            function(points, normals[:3], CENTRE, RADIUS)
        with pytest.raises(PointCloudError, match="centre"):
            function(points, normals, CENTRE[:2], RADIUS)
        with pytest.raises(ConfigError, match="mu must be"):
            function(points, normals, CENTRE, RADIUS, mu=-0.1)
        with pytest.raises(ConfigError, match="num_edges"):
            function(points, normals, CENTRE, RADIUS, num_edges=2)
        with pytest.raises(ConfigError, match="torque_scale"):
            function(points, normals, CENTRE, 0.0)
    with pytest.raises(GraspInputError, match="directions"):
        epsilon_jax(points, normals, CENTRE, RADIUS, directions=np.ones((10, 3)))


@pytest.mark.parametrize("friction", [0.6, 0.3])
def test_epsilon_batch_matches_qhull_with_the_config_friction(friction):
    """``epsilon_batch`` (the planner's scorer: one body, B grasps) uses ``[quality]`` friction and edges."""
    rng = np.random.default_rng(8)
    grasps = [on_sphere(TETRAHEDRON + 0.25 * rng.normal(size=(4, 3))) for _ in range(5)]
    one_sided = rng.normal(size=(4, 3))
    one_sided[:, 2] = -np.abs(one_sided[:, 2]) - 0.8
    grasps.append(on_sphere(one_sided))  # no force closure
    points, normals = (np.stack(a) for a in zip(*grasps))
    config = QualityConfig(friction=friction, num_edges=8)
    values = np.asarray(epsilon_batch(points, normals, CENTRE, RADIUS, config))
    reference = np.array([epsilon_qhull(p, n, CENTRE, RADIUS, mu=friction, num_edges=8) for p, n in zip(points, normals)])
    assert values.shape == (6,) and reference[-1] == 0.0 and np.all(reference[:-1] > 0)
    assert np.array_equal(values > 0, reference > 0)
    assert np.all(values - reference >= -1e-12)
    assert np.all(values - reference <= EPSILON_JAX_ABS_TOL + EPSILON_JAX_REL_TOL * reference)


def test_make_directions_is_deterministic_unit_and_spread():
    d = make_directions(512, seed=5)
    assert d.shape == (512, 6)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(d, make_directions(512, seed=5))
    assert not np.allclose(d, make_directions(512, seed=6))
    assert np.linalg.norm(d.mean(axis=0)) < 0.05  # no preferred direction
    assert np.max(d @ d.T - 2 * np.eye(512)) < 0.999  # no duplicates


# -------------------------------------------------------------------------------------------------
# JAX vs Qhull on random grasps
# -------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def random_sets():
    """120 three-contact and 120 four-contact grasps with their Qhull and batched JAX epsilons.

    The three-contact grasps go through JAX padded with a fourth, zero-normal contact (which
    transmits nothing), so one compiled batch serves both sets and padding is tested too.
    """
    sets = {}
    for n in (3, 4):
        g = dict(zip(("points", "normals", "centre", "scale"), random_grasps(120, n, seed=10 + n)))
        g["reference"] = np.array(
            [epsilon_qhull(p, nn, c, s) for p, nn, c, s in zip(g["points"], g["normals"], g["centre"], g["scale"])]
        )
        sets[n] = g
    padded_points = np.concatenate([sets[3]["points"], sets[3]["points"][:, :1]], axis=1)
    padded_normals = np.concatenate([sets[3]["normals"], np.zeros((120, 1, 3))], axis=1)
    values = np.asarray(
        eps_jax_batch(
            np.concatenate([padded_points, sets[4]["points"]]),
            np.concatenate([padded_normals, sets[4]["normals"]]),
            np.concatenate([sets[3]["centre"], sets[4]["centre"]]),
            np.concatenate([sets[3]["scale"], sets[4]["scale"]]),
        )
    )
    sets[3]["jax"], sets[4]["jax"] = values[:120], values[120:]
    return sets


def test_jax_epsilon_matches_qhull_on_random_grasps(random_sets):
    reference = np.concatenate([g["reference"] for g in random_sets.values()])
    values = np.concatenate([g["jax"] for g in random_sets.values()])
    closure = reference > 0
    assert len(reference) >= 200 and 0.2 < closure.mean() < 0.8
    assert np.all(values[~closure] == 0.0), "reported force closure where Qhull finds none"
    assert np.all(values[closure] > 0.0), "missed force closure"
    error = values - reference
    assert np.min(error) >= -1e-12  # every JAX candidate is an upper bound: errors are one-sided
    assert np.all(np.abs(error) <= EPSILON_JAX_ABS_TOL + EPSILON_JAX_REL_TOL * reference)
    assert np.mean(np.abs(error) < 1e-9) >= 0.98  # almost always the exact nearest facet


def test_batch_matches_single_grasps_and_float32(random_sets):
    g = random_sets[4]
    for i in range(0, 120, 15):
        single = float(eps_jax(g["points"][i], g["normals"][i], g["centre"][i], g["scale"][i]))
        np.testing.assert_allclose(single, g["jax"][i], atol=1e-12)
    g32 = {k: g[k].astype(np.float32) for k in ("points", "normals", "centre", "scale")}
    batch32 = eps_jax_batch(g32["points"], g32["normals"], g32["centre"], g32["scale"])
    assert batch32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(batch32), g["reference"], atol=2e-5)
    # Closure decisions agree except where epsilon is below float32 resolution.
    decided = np.abs(g["reference"]) > 1e-4
    assert np.array_equal((np.asarray(batch32) > 0)[decided], (g["reference"] > 0)[decided])
