"""Property-based tests (hypothesis, fixed seed): the planner step and the GPIS derivatives over random
objects (convex and not, 1 cm to 1 m), palm poses near them and joint states inside the limits; and a
reduced sweep under ``jax_debug_nans``.

Every fitted GPIS here has the same number of samples, so the jitted step compiles once and is reused
for every object and scale (fitting is cached per (shape, scale)).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gpis_jax import gpis as gp
from gpis_jax.objects import ObjectSource, sample_surface
from hands.kinematics import load_hand
from planners.config import PlannerConfig, apply_overrides, load_config
from planners.planner import NUMERICAL, initial_states, make_problem, plan_step
from planners.sweep import run_sweep

SAMPLES = 30  # surface samples of every fitted shape: one GPIS shape, one compilation of the step
POSES = 4  # palm poses per example (one batch)
SCALES = (0.01, 0.05, 0.25, 1.0)  # largest extent of the object, metres
SETTINGS = settings(max_examples=8, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
CONFIG = PlannerConfig(max_steps=50)


def _unit_sphere_points(count, seed):
    v = np.random.default_rng(seed).normal(size=(count, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _ellipsoid():
    axes = np.array([1.0, 0.6, 0.35])
    u = _unit_sphere_points(400, 1)
    points = u * axes
    normals = points / axes**2
    return ObjectSource(name="ellipsoid", points=points, normals=normals / np.linalg.norm(normals, axis=1, keepdims=True))


def _two_spheres():
    """Union of two overlapping spheres (non-convex waist): points of each outside the other."""
    centres, radius = np.array([[-0.6, 0.0, 0.0], [0.6, 0.0, 0.0]]), 1.0
    points, normals = [], []
    for i, c in enumerate(centres):
        u = _unit_sphere_points(300, 2 + i)
        p = c + radius * u
        keep = np.linalg.norm(p - centres[1 - i], axis=1) > radius * 1.02
        points.append(p[keep])
        normals.append(u[keep])
    return ObjectSource(name="two_spheres", points=np.concatenate(points), normals=np.concatenate(normals))


def _mesh(name, mesh):
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.fix_normals()
    return ObjectSource(name=name, mesh=mesh)


SHAPES = {
    "ellipsoid": _ellipsoid,
    "two_spheres": _two_spheres,
    "box": lambda: _mesh("box", trimesh.creation.box([1.0, 0.7, 0.4])),
    "torus": lambda: _mesh("torus", trimesh.creation.torus(major_radius=0.35, minor_radius=0.15,
                                                           major_sections=48, minor_sections=24)),
}


@functools.lru_cache(maxsize=None)
def _unit_samples(shape):
    samples = sample_surface(SHAPES[shape](), count=SAMPLES, seed=0)
    extent = float(np.max(np.ptp(samples.points, axis=0)))
    return samples.points / extent, samples.normals  # largest extent 1


@functools.lru_cache(maxsize=None)
def _fitted(shape, scale):
    points, normals = _unit_samples(shape)
    model, _ = gp.fit(points * scale, normals, gp.GPISConfig(num_samples=SAMPLES), where=f"{shape} x {scale} m")
    assert int(model.num_surface) == SAMPLES
    return model, points * scale


@functools.lru_cache(maxsize=None)
def _dora():
    return load_hand("dora")


@functools.lru_cache(maxsize=None)
def _step():
    return jax.jit(jax.vmap(lambda s, p, c: plan_step(s, p, c)[0], in_axes=(0, None, None)))


@functools.lru_cache(maxsize=None)
def _derivatives():
    return jax.jit(jax.vmap(gp.surface_derivatives, in_axes=(None, 0))), jax.jit(jax.vmap(gp.surface, in_axes=(None, 0)))


def _unit(v):
    v = np.asarray(v, float)
    n = np.linalg.norm(v)
    return v / n if n > 1e-3 else np.array([1.0, 0.0, 0.0])


def _rotation(quaternion):
    w, x, y, z = _unit(quaternion) if np.linalg.norm(quaternion) > 1e-3 else (1.0, 0.0, 0.0, 0.0)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


unit_floats = st.floats(-1.0, 1.0, allow_nan=False)
pose = st.tuples(
    st.tuples(unit_floats, unit_floats, unit_floats),  # direction from the object centre
    st.floats(0.0, 0.15),  # palm standoff beyond the object's radius (m)
    st.tuples(unit_floats, unit_floats, unit_floats, unit_floats),  # palm orientation (quaternion)
    st.lists(st.floats(0.0, 1.0), min_size=8, max_size=8),  # joint angles as a share of each range
)


@SETTINGS
@given(shape=st.sampled_from(sorted(SHAPES)), scale=st.sampled_from(SCALES),
       poses=st.lists(pose, min_size=POSES, max_size=POSES))
def test_a_planner_step_stays_finite_orthonormal_and_inside_the_joint_limits(shape, scale, poses):
    hand = _dora()
    assert hand.dof == 8
    model, points = _fitted(shape, scale)
    problem = make_problem(hand, model, points, jnp.float64)
    centre = np.asarray(model.centre)
    radius = float(np.max(np.linalg.norm(points - centre, axis=1)))
    lower, upper = np.asarray(hand.q_lower), np.asarray(hand.q_upper)
    palm_pos = np.stack([centre + _unit(d) * (radius + s) for d, s, _, _ in poses])
    palm_rot = np.stack([_rotation(r) for _, _, r, _ in poses])
    q = np.stack([lower + np.asarray(f) * (upper - lower) for _, _, _, f in poses])
    states = initial_states(problem, palm_pos, palm_rot, CONFIG, q)
    assert np.isfinite(np.asarray(states.attractors)).all(), "attractor initialisation gave NaN/inf"
    step = _step()
    for _ in range(2):
        states = step(states, problem, CONFIG)
        for name in ("palm_pos", "palm_rot", "q", "attractors"):
            assert np.isfinite(np.asarray(getattr(states, name))).all(), name
        assert not (np.asarray(states.reason) == NUMERICAL).any(), "a step produced NaN/inf (reason NUMERICAL)"
        rot = np.asarray(states.palm_rot)
        assert np.abs(rot @ rot.transpose(0, 2, 1) - np.eye(3)).max() < 1e-9
        assert np.linalg.det(rot).min() > 0
        q_now = np.asarray(states.q)
        assert (q_now >= lower - 1e-12).all() and (q_now <= upper + 1e-12).all()


@SETTINGS
@given(shape=st.sampled_from(sorted(SHAPES)), scale=st.sampled_from(SCALES),
       offsets=st.lists(st.tuples(unit_floats, unit_floats, unit_floats, st.floats(-0.1, 0.1)), min_size=6, max_size=6))
def test_the_gpis_jacobian_matches_central_finite_differences(shape, scale, offsets):
    model, points = _fitted(shape, scale)
    # query points near the surface: a training point moved off it along a random direction
    rng_points = points[np.arange(len(offsets)) * 5 % len(points)]
    query = np.stack([p + scale * 0.05 * _unit(d[:3]) + scale * d[3] * _unit(p - np.asarray(model.centre))
                      for p, d in zip(rng_points, offsets)])
    derivatives, surface = _derivatives()
    got = derivatives(model, jnp.asarray(query))
    h = 1e-6 * scale
    steps = (h * np.eye(3))[:, None, :] + np.zeros((3, len(query), 3))
    plus = [surface(model, jnp.asarray(query + steps[k])) for k in range(3)]
    minus = [surface(model, jnp.asarray(query - steps[k])) for k in range(3)]
    dl = np.stack([(np.asarray(plus[k][0]) - np.asarray(minus[k][0])) / (2 * h) for k in range(3)], axis=-1)
    dn = np.stack([(np.asarray(plus[k][1]) - np.asarray(minus[k][1])) / (2 * h) for k in range(3)], axis=-1)
    dl_got, dn_got = np.asarray(got.dl_dp), np.asarray(got.dn_dp)
    assert np.isfinite(dl_got).all() and np.isfinite(dn_got).all()
    np.testing.assert_allclose(dl_got, dl, rtol=1e-5, atol=1e-6 * np.abs(dl).max())
    np.testing.assert_allclose(dn_got, dn, rtol=1e-4, atol=1e-5 * np.abs(dn).max())


def test_a_reduced_sweep_runs_under_debug_nans():
    config = apply_overrides(load_config(None), poses=4, max_steps=30)
    with jax.debug_nans(True):
        sweep = run_sweep("dora", "sphere", config, progress=False)
    assert sweep.summary["poses"] == 4
    assert sweep.result.feasible.shape == (4,)
    for name in ("palm_pos", "palm_rot", "q"):
        assert np.isfinite(np.asarray(getattr(sweep.result, name))).all(), name
