"""The joint-space-searching baseline (Sec. IV-C): fixed palm, fingers search their joint space.

Like GraspIt!'s auto-close but over many closing directions: the palm stays at its initial pose;
from the natural posture q*, the hand "closes" along ``num_directions`` random directions in joint
space, ``q(t) = clip(q* + t d (q_upper - q_lower), limits)`` for ``t`` in [0, 1], each ``d`` a
random unit vector (fixed seed). Fingers are independent chains when the palm is fixed, so each
direction gives every finger one candidate: the first point along the path where its fingertip
reaches the GPIS surface (``l`` changes sign; refined by bisection). A finger's contact is
acceptable when its fingertip normal opposes the surface normal within ``normal_tol_deg`` (the
attractor planner's threshold; the position is on the surface by construction, within
``position_tol``). Per finger the candidate with the smallest normal error is kept; the grasp is
feasible when every finger has an acceptable contact. Fingers whose tip starts inside the object
have no candidate on that direction.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from gpis_jax import gpis as gp
from gpis_jax.precision import full_precision
from gpis_jax.safe_math import angle_between
from hands.kinematics import fingertip_frames

from .attractors import first_crossing
from .config import BaselineConfig, PlannerConfig
from .planner import CONVERGED, MAX_STEPS, PlannerState, Problem


def closing_directions(dof: int, config: BaselineConfig) -> np.ndarray:
    """Random unit directions in joint space (num_directions, dof), fixed seed."""
    rng = np.random.default_rng(config.seed)
    directions = rng.normal(size=(config.num_directions, dof))
    return directions / np.linalg.norm(directions, axis=1, keepdims=True)


def _close_along(problem: Problem, palm_pos, palm_rot, direction, config: BaselineConfig):
    """One closing direction: per finger (contact q, found, normal error (rad), contact point).

    Each finger f moves along its own part of ``direction`` with its own parameter ``t[f]``: the
    fingers are independent chains, so one FK evaluates all of them at their own ``t``.
    """
    hand, gpis = problem.hand, problem.gpis
    finger_of_joint = np.asarray(hand.finger_of_joint)
    span = hand.q_upper - hand.q_lower

    def joints(t_fingers):
        return jnp.clip(hand.q_star + t_fingers[finger_of_joint] * direction * span, hand.q_lower, hand.q_upper)

    def tip_values(t_fingers):
        tips, _ = fingertip_frames(hand, palm_pos, palm_rot, joints(t_fingers))
        return jax.vmap(lambda p: gp.value(gpis, p))(tips)

    crossed, _, t_contact, start_values = first_crossing(
        tip_values, hand.n_fingers, config.closing_steps, config.bisection_steps, palm_pos.dtype)
    found = crossed & (start_values > 0)  # a tip that starts inside has no candidate
    q_contact = joints(t_contact)
    tips, tip_normals = fingertip_frames(hand, palm_pos, palm_rot, q_contact)
    surface_normals = jax.vmap(lambda p: gp.surface(gpis, p)[1])(tips)
    normal_error = angle_between(tip_normals, -surface_normals)
    return q_contact, found, jnp.where(found, normal_error, jnp.pi), tips


def baseline_search(problem: Problem, palm_pos, palm_rot, directions, config: BaselineConfig, planner: PlannerConfig):
    """Search for ONE palm pose. Returns a :class:`PlannerState`-shaped final state (reason
    CONVERGED when feasible, MAX_STEPS when the search found no feasible grasp)."""
    hand = problem.hand
    q_all, found, error, tips = jax.vmap(
        lambda d: _close_along(problem, palm_pos, palm_rot, d, config))(directions)  # (D, ...)
    best = jnp.argmin(error, axis=0)  # per finger, (n,)
    n = best.shape[0]
    q = q_all[best[np.asarray(hand.finger_of_joint)], jnp.arange(q_all.shape[1])]
    best_error = error[best, jnp.arange(n)]
    best_found = found[best, jnp.arange(n)]
    contacts = tips[best, jnp.arange(n)]
    feasible = jnp.all(best_found & (best_error < jnp.deg2rad(planner.normal_tol_deg)))
    steps = jnp.asarray(directions.shape[0] * config.closing_steps, jnp.int32)
    return PlannerState(
        palm_pos=palm_pos, palm_rot=palm_rot, q=q, attractors=contacts, steps=steps, done=jnp.ones((), bool),
        reason=jnp.where(feasible, CONVERGED, MAX_STEPS).astype(jnp.int32),
        window_palm_pos=palm_pos, window_q=q, window_attractors=contacts,
        position_error=jnp.zeros(n, palm_pos.dtype), normal_error=best_error, surface_error=jnp.zeros(n, palm_pos.dtype),
        best_residual=jnp.zeros((), palm_pos.dtype), best_step=steps,
    )


def _search_batch_fn(problem, palm_pos, palm_rot, directions, config, planner):
    return jax.vmap(lambda p, r: baseline_search(problem, p, r, directions, config, planner))(palm_pos, palm_rot)


# Module level; the search's shape-setting BaselineConfig is static, the planner config (only its
# normal_tol_deg is used) a traced pytree, so other planner gains do not recompile.
_search_batch = jax.jit(_search_batch_fn, static_argnums=(4,))


@full_precision
def search(problem: Problem, palm_pos, palm_rot, config: BaselineConfig, planner: PlannerConfig, chunk: int = 50, progress=None):
    """The baseline for a batch of palm poses (B, 3), (B, 3, 3), in chunks of ``chunk`` poses.

    A short last chunk is padded with copies of its last pose (dropped again), so one batch shape
    compiles. ``config.seed`` only draws the directions on the host and so never recompiles.
    """
    dtype = problem.gpis.centre.dtype
    directions = jnp.asarray(closing_directions(problem.hand.q_star.shape[0], config), dtype)
    static = dataclasses.replace(config, seed=0)  # the jit key: only the shape-setting fields
    palm_pos, palm_rot = np.asarray(palm_pos), np.asarray(palm_rot)
    count = len(palm_pos)
    chunk = max(min(int(chunk), count), 1)
    parts = []
    for start in range(0, count, chunk):
        rows = np.minimum(np.arange(start, start + chunk), count - 1)
        found = _search_batch(problem, jnp.asarray(palm_pos[rows], dtype), jnp.asarray(palm_rot[rows], dtype),
                              directions, static, planner)
        parts.append(jax.tree_util.tree_map(lambda x: x[:min(chunk, count - start)], found))
        if progress is not None:
            progress(min(start + chunk, count), 0)
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *parts)
