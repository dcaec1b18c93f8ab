"""The result of a batch of plans, judged at every level, as host numpy arrays; and its file schemas.

Levels (each a per-pose flag of the FINAL configuration; ``[evaluation]`` holds the tolerances):
- ``converged``: the planner's own convergence test (fingertips on their attractors, normals within
  ``normal_tol_deg``, attractors on the zero level) with every joint inside its limits: the paper's
  planning success (Table I). For the baseline, its closing search's test (the same thresholds).
- ``on_surface``: every fingertip within ``position_tol + surface_tol`` of the object's surface,
  joints inside their limits: a grasp exists at all. The surface is the object's MESH when it came
  from one (exact distance, ``contact_distance``), else the GPIS zero level (first order): the GPIS
  fitted to ~60 samples can grow sheets of zero level centimetres off the real surface (the banana's
  concave side), and a fingertip resting on such a sheet touches nothing.
- ``collision_free``: no hand point deeper than ``penetration_tol`` inside the object.
  ``penetration`` is the deepest signed distance of the link sample points (all links, the
  fingertips included): on the object's MESH when it came from one (exact, ``gpis_jax.mesh_distance``),
  else on the GPIS (first order); ``penetration_source`` in ``results.json`` says which. Sweeps
  also check from the object's side (``[evaluation] object_points``, default 1,024 surface points):
  ``penetration`` is at least the deepest of them inside a non-tip link geom (exact box/capsule
  distances, :mod:`hands.geom_depth`), which sees an object poking between a big geom's points.
- ``self_collision_free``: no link-link overlap deeper than ``penetration_tol`` between the real
  link geoms (MuJoCo C, :func:`hands.collision.self_penetration_mujoco`), pairs that touch by design excepted.
- ``force_closure``: Ferrari-Canny epsilon > 0 with the ``[quality]`` friction (paper: CoF 0.6), at
  the grasp's contacts: the fingertip positions with the inward normals of the judging surface there
  (the mesh's closest triangle when there is a mesh, else the GPIS normal); ``quality`` is that epsilon.
- ``feasible`` = on_surface & collision_free & self_collision_free & force_closure: a grasp a hand
  can take. It does NOT require ``converged``: the 10-degree normal alignment is the planner's stopping
  test, not a property a grasp needs, so the baseline and the planner are judged alike.

Attempts (``[grid] attempts``, :func:`planners.grid.attempt_starts`): when the planner started
several times from each grid point, :func:`best_attempts` keeps one grasp per point: with ``[grid]
keep = "converged"`` (default) the feasible attempt of the largest epsilon among those whose plan also
converged, else among the feasible ones (``keep = "quality"``: among the feasible ones alone); else
the first converged one; else the first. Why prefer converged: an unconverged feasible plan stopped
with a fingertip normal up to tens of degrees off the surface's, its pad tilted into the object
(measured, LEAP x teacan, 64 poses, CPU: median penetration 2.1 mm for feasible unconverged grasps
against 0.57 mm for feasible converged ones). So a point counts as
feasible (or converged) when any of its attempts is; ``attempt`` records which was kept,
``attempt_feasible`` every attempt's flag and ``attempt_planned`` which attempts ran at all (with
``[grid] retry = "failed"`` an attempt runs only where the earlier ones found no grasp of the kind kept
first, :func:`preferred_attempts`:
``planners.attempts``; one that did not run counts as not feasible). ``results.json`` reports each
attempt's feasible rate, how many points it ran on, and the feasible rate after the first k
attempts (the same in both retry modes).

Rates (:func:`result_rates`): ``converged_rate`` and ``feasible_rate`` are shares of all poses;
``collision_free_rate``, ``self_collision_free_rate`` and ``force_closure_rate`` are shares of all poses
that are converged AND pass that test (the contacts of an unconverged plan mean little).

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
from hands.collision import self_penetration_mujoco
from hands.geom_depth import link_geoms, pose_points_depth
from hands.kinematics import pose_fingertip_frames, pose_hand, pose_link_points

from .config import KEEP_RULES, Config
from .planner import CONVERGED, REASONS, Problem, PlannerState, bucket_rows
from .grid import attempt_rows
from .quality import epsilon_batch
from .program_cache import cached_jit

MIN_JUDGED_ROWS = 16  # summarize pads smaller batches to this (one compile serves every small attempt round)
LEVELS = ("converged", "on_surface", "collision_free", "self_collision_free", "force_closure", "feasible")


class GraspResult(NamedTuple):
    """Per pose (leading axis B): palm_pos (B,3) m, palm_rot (B,3,3), q (B,dof) rad; the level flags
    (B,) of the module docstring; reason (B,) int (planner.REASONS), steps (B,), position_error (B,n)
    m, normal_error_deg (B,n) (the planner's last measured deviations), contact_points (B,n,3) m
    (the fingertips), contact_normals (B,n,3) (outward GPIS normals there), contact_distance (B,n) m
    (each fingertip's signed distance to the surface that judges contact: the mesh when the object
    came from one, else the GPIS, first order), attractors (B,n,3) m,
    contact_variance (B,n) (Eq. 6 at the attractors, clamped), variance_negative (B,n), penetration
    (B,) m (deepest link point inside the object, or object point inside a non-tip link geom when
    ``object_points`` are given; 0 when apart), self_penetration (B,) m (deepest
    link-link overlap), within_limits (B,), quality (B,) Ferrari-Canny epsilon (0 unless on_surface);
    attempt (B,) int: the attempt kept (module docstring; 0 with one attempt), attempt_feasible (B, A)
    bool: the feasible flag of each of the A attempts, attempt_planned (B, A) bool: which of them ran."""

    palm_pos: np.ndarray
    palm_rot: np.ndarray
    q: np.ndarray
    converged: np.ndarray
    on_surface: np.ndarray
    collision_free: np.ndarray
    self_collision_free: np.ndarray
    force_closure: np.ndarray
    feasible: np.ndarray
    reason: np.ndarray
    steps: np.ndarray
    position_error: np.ndarray
    normal_error_deg: np.ndarray
    contact_points: np.ndarray
    contact_normals: np.ndarray
    contact_distance: np.ndarray
    attractors: np.ndarray
    contact_variance: np.ndarray
    variance_negative: np.ndarray
    penetration: np.ndarray
    self_penetration: np.ndarray
    within_limits: np.ndarray
    quality: np.ndarray
    attempt: np.ndarray
    attempt_feasible: np.ndarray
    attempt_planned: np.ndarray


def _evaluate_one(problem: Problem, state: PlannerState, gpis_depth: bool, object_points=None):
    """What the judge needs of ONE state: tips, their GPIS distance and normals, the attractors'
    variance, the link points, the deepest link point by the GPIS (only when ``gpis_depth``: a mesh
    object's penetration is judged on the mesh, and the GPIS at every link point of every row was
    most of the judge's time, 26 of 36 s for 2,048 Allegro rows on the 2-core CPU), the limits, and
    the deepest of ``object_points`` (M, 3) inside a non-tip link geom (0 when None)."""
    gpis, hand = problem.gpis, problem.hand
    pose = pose_hand(hand, state.palm_pos, state.palm_rot, state.q)  # one FK pass: tips, link points, geoms
    tips, _ = pose_fingertip_frames(hand, pose)
    tip_distance = jax.vmap(lambda p: gp.signed_distance(gpis, p))(tips)
    tip_normals = jax.vmap(lambda p: gp.surface(gpis, p)[1])(tips)
    variance, negative = jax.vmap(lambda p: gp.variance(gpis, p))(state.attractors)
    points = pose_link_points(hand, pose)
    depth = jnp.zeros((), points.dtype)
    if gpis_depth:
        depth = jnp.maximum(jnp.max(-jax.vmap(lambda p: gp.signed_distance(gpis, p))(points)), 0.0)
    within = jnp.all((state.q >= hand.q_lower) & (state.q <= hand.q_upper))
    object_depth = jnp.zeros((), points.dtype)
    if object_points is not None:
        object_depth = pose_points_depth(link_geoms(hand), pose, object_points)
    return tips, tip_distance, tip_normals, variance, negative, points, depth, within, object_depth


def _pad_rows(tree, rows: int):
    """Every leaf of ``tree`` (leading batch axis) padded to ``rows`` rows with copies of row 0."""
    def pad(leaf):
        leaf = jnp.asarray(leaf)
        extra = rows - leaf.shape[0]
        return leaf if extra <= 0 else jnp.concatenate([leaf, jnp.repeat(leaf[:1], extra, axis=0)])
    return jax.tree_util.tree_map(pad, tree)


_evaluate = cached_jit("evaluate", lambda problem, states, gpis_depth, object_points: jax.vmap(
    lambda s: _evaluate_one(problem, s, gpis_depth, object_points))(states), static_argnums=(2,))


def torque_scale(surface_points, centre) -> float:
    """The quality's torque scale L (m): the object's radius, the largest centre-to-sample distance."""
    return float(np.max(np.linalg.norm(np.asarray(surface_points) - np.asarray(centre), axis=1)))


@full_precision
def summarize(problem: Problem, states: PlannerState, config: Config = Config(), *,
              mesh_distance=None, planner_tolerances=None, object_points=None) -> GraspResult:
    """Judge final planner states (batched) at every level: a :class:`GraspResult` (host numpy).

    ``mesh_distance``: a :class:`gpis_jax.mesh_distance.MeshDistance` of the object's mesh, used for
    ``penetration`` when given (else the GPIS). ``planner_tolerances``: the :class:`PlannerConfig`
    whose ``position_tol``/``surface_tol`` define ``on_surface`` (default ``config.planner``).
    ``object_points``: (M, 3) object surface points (world, m); when given, ``penetration`` is also
    at least the deepest of them inside a non-tip link geom (:mod:`hands.geom_depth`: objects poking
    between the link sample points of a big geom).
    """
    tolerances = planner_tolerances or config.planner
    count = int(np.shape(states.done)[0])
    rows = max(bucket_rows(count), MIN_JUDGED_ROWS)  # batch sizes vary (attempt rounds): compile per bucket only
    padded = _pad_rows(states, rows)
    if object_points is not None:
        object_points = jnp.asarray(object_points, np.asarray(padded.palm_pos).dtype)
    tips, tip_distance, tip_normals, variance, negative, points, gpis_depth, within, object_depth = jax.tree_util.tree_map(
        lambda leaf: np.asarray(leaf)[:count], _evaluate(problem, padded, mesh_distance is None, object_points))
    states = jax.tree_util.tree_map(np.asarray, states)
    if mesh_distance is not None:
        penetration = mesh_distance.depth(points.reshape(-1, 3)).reshape(points.shape[:2]).max(axis=1)
        # contacts judged on the real surface: the GPIS zero level can have sheets centimetres off it
        contact_distance, _, mesh_normals = mesh_distance.closest(tips.reshape(-1, 3))
        contact_distance = contact_distance.reshape(tips.shape[:2])
        judged_normals = mesh_normals.reshape(tips.shape).astype(tip_normals.dtype)
    else:
        penetration = gpis_depth
        contact_distance, judged_normals = tip_distance, tip_normals
    if object_points is not None:
        penetration = np.maximum(penetration, object_depth)
    self_penetration, _ = self_penetration_mujoco(problem.hand, states.q)
    tol = config.evaluation.penetration_tol
    converged = (states.reason == CONVERGED) & within
    on_surface = within & np.all(np.abs(contact_distance) <= tolerances.position_tol + tolerances.surface_tol, axis=1)
    centre = problem.gpis.centre
    epsilon = np.asarray(epsilon_batch(*_pad_rows((tips, -judged_normals), rows), centre,
                                       torque_scale(problem.surface_points, centre), config.quality))[:count]
    quality = np.where(on_surface, epsilon, 0.0)
    collision_free = penetration < tol
    self_collision_free = np.asarray(self_penetration) < tol
    force_closure = quality > 0
    feasible = on_surface & collision_free & self_collision_free & force_closure
    return GraspResult(
        palm_pos=states.palm_pos, palm_rot=states.palm_rot, q=states.q, converged=converged,
        on_surface=on_surface, collision_free=collision_free, self_collision_free=self_collision_free,
        force_closure=force_closure, feasible=feasible,
        reason=states.reason, steps=states.steps, position_error=states.position_error,
        normal_error_deg=np.degrees(states.normal_error), contact_points=tips, contact_normals=tip_normals,
        contact_distance=np.asarray(contact_distance, tip_distance.dtype),
        attractors=states.attractors, contact_variance=variance, variance_negative=negative,
        penetration=penetration, self_penetration=np.asarray(self_penetration), within_limits=within, quality=quality,
        attempt=np.zeros(len(converged), np.int32), attempt_feasible=feasible[:, None],
        attempt_planned=np.ones((len(converged), 1), bool),
    )


def preferred_attempts(feasible, converged, keep: str) -> np.ndarray:
    """Bool array like ``feasible``: the attempts of the kind that ``[grid] keep`` keeps first, feasible
    and converged (``keep = "converged"``) or feasible (``"quality"``). One home for the rule: the
    ranking of :func:`best_attempts` and the stop test of ``retry = "failed"`` (``planners.attempts``)."""
    if keep not in KEEP_RULES:
        raise ValueError(f"best_attempts: keep {keep!r} unknown; rules: {', '.join(KEEP_RULES)}")
    feasible = np.asarray(feasible, bool)
    return feasible & np.asarray(converged, bool) if keep == "converged" else feasible


def best_attempts(result: GraspResult, attempts: int, planned=None, keep: str = "converged") -> GraspResult:
    """One grasp per grid point from a result of ``attempts`` starts per point, attempt-major
    (row ``k * B + i``: attempt k of point i; :func:`planners.grid.attempt_rows`): per point, with
    ``keep = "converged"`` (``[grid] keep``), the feasible and converged attempt of the largest
    quality, else the feasible attempt of the largest quality; with ``keep = "quality"`` the feasible
    attempt of the largest quality; else (both) the first converged attempt, else attempt 0 (module
    docstring). ``planned`` (A*B,) bool: the rows that were planned (None: all); the others
    hold placeholders and are never kept (attempt 0 of every point must be planned). Returns a
    :class:`GraspResult` of B rows."""
    rows = len(result.feasible)
    planned = np.ones(rows, bool) if planned is None else np.asarray(planned, bool)
    if rows % attempts or planned.shape != (rows,):
        raise ValueError(f"best_attempts: {rows} rows are not {attempts} attempts of the same grid "
                         f"(or planned has shape {planned.shape})")
    if attempts == 1:
        return result
    points = rows // attempts
    by_point = lambda values: np.asarray(values).reshape((attempts, points) + np.shape(values)[1:])  # noqa: E731
    ran = by_point(planned)
    if not ran[0].all():
        raise ValueError("best_attempts: attempt 0 of every grid point must be planned")
    feasible, converged, quality = by_point(result.feasible) & ran, by_point(result.converged) & ran, by_point(result.quality)
    # tiers: preferred (preferred_attempts) > feasible > converged > neither > not planned;
    # within a feasible tier the larger quality (scaled into [0, 1) so it never crosses a tier)
    tier = np.where(feasible, 2 + preferred_attempts(feasible, converged, keep), np.where(converged, 1, np.where(ran, 0, -1)))
    within = np.where(feasible, np.clip(quality, 0.0, None), 0.0)
    rank = tier + within / (1.0 + within.max(initial=0.0))
    attempt = np.argmax(rank, axis=0)  # the first of equal ranks: attempt 0 when none is feasible or converged
    chosen = attempt_rows(attempt, points)
    kept = result._replace(attempt=attempt.astype(np.int32), attempt_feasible=feasible.T, attempt_planned=ran.T)
    per_point = ("attempt", "attempt_feasible", "attempt_planned")
    return GraspResult(*[value if name in per_point else np.asarray(value)[chosen]
                         for name, value in kept._asdict().items()])


def _statistics(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"count": 0}
    return {"count": int(values.size), "min": int(values.min()), "median": float(np.median(values)),
            "mean": float(values.mean()), "p90": float(np.percentile(values, 90)), "max": int(values.max())}


def _median(values):
    return float(np.median(values)) if values.size else None


def result_rates(result: GraspResult) -> dict:
    """The rates and statistics of a batch (the outcome part of ``results.json``; see the module docstring)."""
    converged, feasible = result.converged, result.feasible
    rates = {
        "poses": int(len(converged)),
        "converged_rate": float(converged.mean()),
        "collision_free_rate": float((converged & result.collision_free).mean()),
        "self_collision_free_rate": float((converged & result.self_collision_free).mean()),
        "force_closure_rate": float((converged & result.force_closure).mean()),
        "feasible_rate": float(feasible.mean()),
        "converged": int(converged.sum()),
        "feasible": int(feasible.sum()),
        "force_closure_share_of_collision_free_converged": (
            float(result.force_closure[converged & result.collision_free].mean())
            if (converged & result.collision_free).any() else None),
        "reasons": {name: int(np.sum(result.reason == code)) for code, name in REASONS.items() if code},
        "steps_all": _statistics(result.steps),
        "steps_converged": _statistics(result.steps[converged]),
        "quality_mean_converged": float(result.quality[converged].mean()) if converged.any() else 0.0,
        "quality_mean_feasible": float(result.quality[feasible].mean()) if feasible.any() else 0.0,
        "penetration_median_converged_m": _median(result.penetration[converged]),
        "penetration_median_feasible_m": _median(result.penetration[feasible]),
        "self_penetration_median_converged_m": _median(result.self_penetration[converged]),
        "attempts": int(result.attempt_feasible.shape[1]),
        "feasible_rate_by_attempt": [float(rate) for rate in result.attempt_feasible.mean(axis=0)],
        "points_planned_by_attempt": result.attempt_planned.sum(axis=0).tolist(),
        "feasible_rate_within_attempts": [float(rate) for rate in
                                          np.logical_or.accumulate(result.attempt_feasible, axis=1).mean(axis=0)],
        "kept_attempt_counts": np.bincount(result.attempt, minlength=result.attempt_feasible.shape[1]).tolist(),
    }
    return rates


def results_document(result: GraspResult, *, hand, object_name: str, object_source: str, method: str,
                     fit_report: gp.FitReport, torque_scale_m: float, timing: dict, device: str,
                     dtype: str, config: Config, penetration_source: str = "gpis",
                     fidelity: dict | None = None, object_spec: str | None = None,
                     scale: float | None = None) -> dict:
    """The ``results.json`` schema: what was planned, how it went, how long it took, with what config.

    ``timing``: ``wall_s_total``, ``run_s`` (planning without compile), ``compile_s``, ``iterations``,
    optionally ``rows`` (the starts planned; default: the grid poses), ``retry`` and ``rounds`` (the
    attempt mode resolved and the planning rounds run, ``planners.attempts``).
    ``fidelity``: the GPIS's errors at held-out surface samples and the guard's verdict
    (:func:`gpis_jax.fidelity.fidelity_guard`), written as ``gpis_fidelity`` (null if not measured).
    """
    batch = int(timing.get("rows", len(result.converged)))  # rows planned: every attempt of every grid pose
    iterations = max(timing["iterations"], 1)
    return {
        "hand": {"name": hand.name, "dof": int(hand.dof), "fingers": list(hand.finger_names)},
        "object": {"name": object_name, "source": str(object_source),
                   "spec": None if object_spec is None else str(object_spec), "scale": scale},
        "method": method,
        **result_rates(result),
        "penetration_source": penetration_source,
        "contact_source": penetration_source,  # on_surface and force closure are judged on the same surface
        "gpis": dataclasses.asdict(fit_report),
        "gpis_fidelity": fidelity,
        "torque_scale_m": torque_scale_m,
        "timing": {
            "wall_s_total": timing["wall_s_total"],
            "wall_s_plan_without_compile": timing["run_s"],
            "compile_s": timing["compile_s"],
            "loop_iterations": timing["iterations"],
            "rows_planned": batch,
            "retry": timing.get("retry"),
            "rounds": timing.get("rounds", 1),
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
