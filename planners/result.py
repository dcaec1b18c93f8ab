"""The result of a batch of plans (Eq. 1 and beyond), as host numpy arrays.

Feasible in the paper's sense (``success``) = converged with every joint inside its limits. The
paper checks only fingertips; ``collision_free`` additionally asks that no sample point on any
hand link lies deeper than ``penetration_tol`` inside the GPIS (``penetration`` is the deepest
first-order signed distance ``-l / |dl/dp|`` over the link points, in metres, 0 when outside).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpis_jax import gpis as gp
from gpis_jax.precision import full_precision
from gpis_jax.safe_math import safe_norm
from hands.kinematics import link_points

from .config import PlannerConfig
from .planner import CONVERGED, Problem, PlannerState


class GraspResult(NamedTuple):
    """Per pose (leading axis B): palm_pos (B,3) m, palm_rot (B,3,3), q (B,dof) rad, success (B,),
    collision_free (B,), reason (B,) int (planner.REASONS), steps (B,), position_error (B,n) m,
    normal_error_deg (B,n), contact_points (B,n,3) m (the attractors), contact_normals (B,n,3)
    (outward GPIS normals), contact_variance (B,n) (Eq. 6, clamped), variance_negative (B,n),
    penetration (B,) m, within_limits (B,)."""

    palm_pos: np.ndarray
    palm_rot: np.ndarray
    q: np.ndarray
    success: np.ndarray
    collision_free: np.ndarray
    reason: np.ndarray
    steps: np.ndarray
    position_error: np.ndarray
    normal_error_deg: np.ndarray
    contact_points: np.ndarray
    contact_normals: np.ndarray
    contact_variance: np.ndarray
    variance_negative: np.ndarray
    penetration: np.ndarray
    within_limits: np.ndarray


def signed_distance(gpis, point):
    """First-order signed distance (m) of a world point to the GPIS zero level, ``l / |dl/dp|``.

    ``dl/dp`` is taken as the GP's own gradient output ``n / p_max`` (Eq. 5, 37), which is one
    posterior mean evaluation instead of a Jacobian: cheap enough for every link point of every pose.
    """
    y = gp.mean(gpis, point)
    return y[0] * gpis.scale / jnp.maximum(safe_norm(y[1:]), 1e-6)


def _evaluate_one(problem: Problem, state: PlannerState):
    gpis, hand = problem.gpis, problem.hand
    surface = jax.vmap(lambda p: gp.surface(gpis, p))(state.attractors)
    variance, negative = jax.vmap(lambda p: gp.variance(gpis, p))(state.attractors)
    points = link_points(hand, state.palm_pos, state.palm_rot, state.q)
    depth = jnp.max(-jax.vmap(lambda p: signed_distance(gpis, p))(points))
    within = jnp.all((state.q >= hand.q_lower) & (state.q <= hand.q_upper))
    return surface[1], variance, negative, jnp.maximum(depth, 0.0), within


_evaluate = jax.jit(lambda problem, states: jax.vmap(lambda s: _evaluate_one(problem, s))(states))


@full_precision
def summarize(problem: Problem, states: PlannerState, config: PlannerConfig) -> GraspResult:
    """Turn final planner states (batched) into a :class:`GraspResult`."""
    normals, variance, negative, penetration, within = jax.tree_util.tree_map(np.asarray, _evaluate(problem, states))
    states = jax.tree_util.tree_map(np.asarray, states)
    success = (states.reason == CONVERGED) & within
    return GraspResult(
        palm_pos=states.palm_pos, palm_rot=states.palm_rot, q=states.q, success=success,
        collision_free=success & (penetration < config.penetration_tol), reason=states.reason,
        steps=states.steps, position_error=states.position_error,
        normal_error_deg=np.degrees(states.normal_error), contact_points=states.attractors,
        contact_normals=normals, contact_variance=variance, variance_negative=negative,
        penetration=penetration, within_limits=within,
    )
