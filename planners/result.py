"""The result of a batch of plans (Eq. 1 and beyond), as host numpy arrays, and its file schemas.

Feasible in the paper's sense (``success``) = converged with every joint inside its limits. The
paper checks only fingertips; ``collision_free`` additionally asks that no sample point on any
hand link lies deeper than ``[evaluation] penetration_tol`` inside the GPIS (``penetration`` is the
deepest first-order signed distance ``-l / |dl/dp|`` over the link points, in metres, 0 when
outside). ``quality`` is the Ferrari-Canny epsilon of the contacts (0 where the plan did not succeed).

This module also owns what a sweep writes: :func:`results_document` is the schema of
``results.json`` and :func:`result_arrays` that of ``grasps.npz``; writers only serialise them.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpis_jax import gpis as gp
from gpis_jax.precision import full_precision
from hands.kinematics import link_points

from .config import Config
from .planner import CONVERGED, REASONS, Problem, PlannerState
from .quality import epsilon_batch


class GraspResult(NamedTuple):
    """Per pose (leading axis B): palm_pos (B,3) m, palm_rot (B,3,3), q (B,dof) rad, success (B,),
    collision_free (B,), reason (B,) int (planner.REASONS), steps (B,), position_error (B,n) m,
    normal_error_deg (B,n), contact_points (B,n,3) m (the attractors), contact_normals (B,n,3)
    (outward GPIS normals), contact_variance (B,n) (Eq. 6, clamped), variance_negative (B,n),
    penetration (B,) m, within_limits (B,), quality (B,) Ferrari-Canny epsilon (0 unless success)."""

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
    quality: np.ndarray


def _evaluate_one(problem: Problem, state: PlannerState):
    gpis, hand = problem.gpis, problem.hand
    surface = jax.vmap(lambda p: gp.surface(gpis, p))(state.attractors)
    variance, negative = jax.vmap(lambda p: gp.variance(gpis, p))(state.attractors)
    points = link_points(hand, state.palm_pos, state.palm_rot, state.q)
    depth = jnp.max(-jax.vmap(lambda p: gp.signed_distance(gpis, p))(points))
    within = jnp.all((state.q >= hand.q_lower) & (state.q <= hand.q_upper))
    return surface[1], variance, negative, jnp.maximum(depth, 0.0), within


_evaluate = jax.jit(lambda problem, states: jax.vmap(lambda s: _evaluate_one(problem, s))(states))


def torque_scale(surface_points, centre) -> float:
    """The quality's torque scale L (m): the object's radius, the largest centre-to-sample distance."""
    return float(np.max(np.linalg.norm(np.asarray(surface_points) - np.asarray(centre), axis=1)))


@full_precision
def summarize(problem: Problem, states: PlannerState, config: Config = Config()) -> GraspResult:
    """Turn final planner states (batched) into a :class:`GraspResult` (host numpy)."""
    normals, variance, negative, penetration, within = jax.tree_util.tree_map(np.asarray, _evaluate(problem, states))
    states = jax.tree_util.tree_map(np.asarray, states)
    success = (states.reason == CONVERGED) & within
    centre = problem.gpis.centre
    epsilon = epsilon_batch(states.attractors, -normals, centre,
                            torque_scale(problem.surface_points, centre), config.quality)
    return GraspResult(
        palm_pos=states.palm_pos, palm_rot=states.palm_rot, q=states.q, success=success,
        collision_free=success & (penetration < config.evaluation.penetration_tol), reason=states.reason,
        steps=states.steps, position_error=states.position_error,
        normal_error_deg=np.degrees(states.normal_error), contact_points=states.attractors,
        contact_normals=normals, contact_variance=variance, variance_negative=negative,
        penetration=penetration, within_limits=within, quality=np.where(success, np.asarray(epsilon), 0.0),
    )


def _statistics(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"count": 0}
    return {"count": int(values.size), "min": int(values.min()), "median": float(np.median(values)),
            "mean": float(values.mean()), "p90": float(np.percentile(values, 90)), "max": int(values.max())}


def result_rates(result: GraspResult) -> dict:
    """The rates and statistics of a batch (the outcome part of ``results.json``)."""
    success = result.success
    return {
        "poses": int(len(success)),
        "success_rate": float(success.mean()),
        "collision_free_rate": float(result.collision_free.mean()),
        "successes": int(success.sum()),
        "reasons": {name: int(np.sum(result.reason == code)) for code, name in REASONS.items() if code},
        "steps_all": _statistics(result.steps),
        "steps_success": _statistics(result.steps[success]),
        "quality_mean_success": float(result.quality[success].mean()) if success.any() else 0.0,
        "penetration_median_success_m": float(np.median(result.penetration[success])) if success.any() else None,
    }


def results_document(result: GraspResult, *, hand, object_name: str, object_source: str, method: str,
                     fit_report: gp.FitReport, torque_scale_m: float, timing: dict, device: str,
                     dtype: str, config: Config) -> dict:
    """The ``results.json`` schema: what was planned, how it went, how long it took, with what config.

    ``timing``: ``wall_s_total``, ``run_s`` (planning without compile), ``compile_s``, ``iterations``.
    """
    batch = len(result.success)
    iterations = max(timing["iterations"], 1)
    return {
        "hand": {"name": hand.name, "dof": int(hand.dof), "fingers": list(hand.finger_names)},
        "object": {"name": object_name, "source": str(object_source)},
        "method": method,
        **result_rates(result),
        "gpis": dataclasses.asdict(fit_report),
        "torque_scale_m": torque_scale_m,
        "timing": {
            "wall_s_total": timing["wall_s_total"],
            "wall_s_plan_without_compile": timing["run_s"],
            "compile_s": timing["compile_s"],
            "loop_iterations": timing["iterations"],
            "us_per_loop_iteration": timing["run_s"] * 1e6 / iterations,
            "us_per_pose_step_amortised": timing["run_s"] * 1e6 / (iterations * batch),
        },
        "device": device,
        "dtype": dtype,
        "config": config.to_dict(),
    }


def result_arrays(result: GraspResult, grid, surface_points) -> dict:
    """The ``grasps.npz`` schema: every :class:`GraspResult` field, the palm grid and the GPIS samples."""
    arrays = {name: np.asarray(value) for name, value in result._asdict().items()}
    arrays.update(
        azimuth=grid.azimuth, polar=grid.polar, initial_palm_pos=grid.palm_pos,
        initial_palm_rot=grid.palm_rot, radius=grid.radius,
        surface_points=np.asarray(surface_points), reason_names=np.array([REASONS[k] for k in sorted(REASONS)]),
    )
    return arrays
