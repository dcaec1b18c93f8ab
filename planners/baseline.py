"""The joint-space-searching baseline (Sec. IV-C): fingers close along random joint-space paths.

The paper's baseline is "similar to the auto-closing method provided by GraspIt! but provides a
wider variety in finger joint configurations, in which the fingers search in the whole joint space
and the palm is fixed at the initial palm poses" (Sec. IV-C). Its details are not given. Two modes
(``[baseline] approach``):

``"fixed"`` (the paper's words; ``configs/paper.toml``; the previous behaviour exactly). The palm
stays at the grid pose. From the natural posture q*, the hand "closes" along ``num_directions``
random directions in joint space, ``q(t) = clip(q* + t d (q_upper - q_lower), limits)`` for ``t``
in [0, 1], each ``d`` a random unit vector (fixed seed). Fingers are independent chains when the
palm is fixed, so each direction gives every finger one candidate: the first point along the path
where its fingertip reaches the GPIS surface (``l`` changes sign; refined by bisection). Fingers
whose tip starts inside the object have no candidate on that direction. A candidate's normal error
is the angle between the fingertip normal and ``-n`` (the inward surface normal); per finger the
candidate with the smallest normal error is kept. The search's own test (reason ``CONVERGED``) is
the attractor planner's threshold: every finger has a candidate with its normal error below
``normal_tol_deg`` (the position is on the surface by construction, within ``position_tol``).
Measured (H100, 400 poses, DoraHand): feasible on 0 %, 0.2 % and 0 % of the poses of the teacan,
mustard bottle and banana. At the grid's palm distance (``planners/grid.py``: the foremost fingertip
at q* just touches the plane bounding the object) most fingers reach nothing or only the near face,
and a fingertip crossing says nothing of the other links, which sink into the object.

Which is "the baseline": the paper fixes the palm, so ``configs/paper.toml`` says ``"fixed"``, the
mode to state the paper's comparison as it ran. The defaults (and ``configs/table2.toml``) say
``"search"``: at the grid distance a fixed palm almost never reaches a grasp (above), which makes
the comparison with the planner, whose palm moves, say little; the search keeps the baseline's
idea (random joint-space closing, no optimisation of the hand) and adds only what GraspIt!'s
auto-grasp itself does, plus a choice among the grasps it finds.

``"search"`` (the default: GraspIt!'s approach, open, auto-close, made a search; beyond the paper):
- Approach (GraspIt!'s "approach to contact"): the palm moves along its own approach axis ``a``
  (world ``R_world_palm a``: toward the object's centre on the grid; the orientation is never
  changed, so each grid pose stays one approach direction) until the palm first touches the GPIS:
  the first depth, within ``approach_depth * d_tip`` (``d_tip``: the fingertip standoff of the grid's
  reach rule; 1 brings the palm origin to the plane bounding the object), where a palm link point
  lies deeper than ``penetration_tol`` (:func:`palm_contact_depth`; samples + bisection). The
  closing search runs at ``approach_steps`` depths evenly from 0 to that contact depth.
- Open, then close: each path runs through q*, ``t`` in [-1, 1]: it starts opened to
  ``q* - d span`` and closes through q* to ``q* + d span``, so a fingertip that q* already puts inside
  the object (the palm moved in) still gets a candidate from the open side. The first
  outside-to-inside crossing is the candidate, as in ``"fixed"``.
- Link check (GraspIt! stops a link at its contact): a candidate is acceptable only if no link
  sample point of its finger (``Hand.link_point_*``: the points the sweep judges
  ``collision_free`` on; the planner's coarser clearance points missed penetrations between them)
  lies deeper than ``penetration_tol`` inside the GPIS at the contact, by the first-order depth
  ``-l p_max`` (as ``planners/clearance.py`` picks its worst points). Only the contact configuration
  is checked, not the path to it (a link that passed through a thin part and left again is missed;
  the sweep's mesh check still judges it).
- Finger choice: the fingers choose in order. The first takes its smallest-normal-error candidate
  (as in ``"fixed"``); each later one the candidate of smallest ``(1 - w) e + w |sum_i n_i|``,
  ``w = balance_weight``, ``e`` its normal error (rad) and ``|sum_i n_i|`` the norm of the sum of the
  unit inward normals chosen so far and its own (0: unit normal forces balance; a cheap stand-in for
  force closure that needs no friction coefficient, so the baseline is not tuned to the quality
  metric, and GraspIt!'s planners rank grasps by quality too). Only candidates whose
  self-collision spheres (:mod:`hands.collision`) overlap those of the fingers already chosen by at
  most ``penetration_tol`` compete (GraspIt! detects link-link contacts; finger-finger pairs only:
  the palm's sphere cover bulges 8-14 mm, as ``planners/clearance.py`` notes). A finger with no such candidate takes its best overlapping one, marked ``overlapping``:
  the spheres bulge beyond the links, so the sweep's exact MuJoCo check has the last word.
- Depth choice: of the depths, the one whose grasp ranks best is returned, lexicographically
  (:func:`_depth_rank`): fewest fingers without an acceptable contact, then fewest overlapping
  fingers, then the best balance of the contact normals (``|m|``, the distance from the origin to
  the convex hull of the inward normals, :func:`planners.attractors.min_norm_weights`, the measure of
  the planner's opposition term), then fewest fingers beyond ``normal_tol_deg``, then the smallest
  worst normal error; ties keep the shallower depth.
The returned ``palm_pos`` is the chosen depth's. No threshold depends on the object or the hand
beyond their geometry (``d_tip``, the link points).

Measured (2-core CPU, the default 64-pose grid, feasible as ``planners/result.py`` judges it;
``"fixed"`` -> ``"search"``): DoraHand teacan 0 -> 21.9 %, mustard bottle 0 -> 0 %, banana 0 -> 0 %;
Allegro 0 -> 28.1, 40.6, 14.1 %; LEAP 0, 0, 1.6 -> 0, 7.8, 17.2 %. The attractor planner on the same
grid: 53.1, 26.6, 7.8 % (Dora), 50.0, 39.1, 17.2 % (Allegro), 37.5, 50.0, 23.4 % (LEAP). Where the
search still fails, one finger finds no acceptable contact (the DoraHand's three flat pads on the
large bottle or the thin banana, with only the depth to adjust) or adjacent parallel fingers collide
(LEAP on the teacan): the palm's orientation stays the grid's.

One code path serves both modes: ``"fixed"`` is the search with one depth at the grid pose
(``max_depth = 0``), paths from q* (``t = s``), the link and self-collision checks off
(``penetration_tol = inf``) and the smallest normal error for every finger (``balance_weight = 0``);
it reproduces the previous implementation bit for bit (checked on float32 sweeps) and takes about
three times its time (2-core CPU, 64 poses: 1.4 s -> 4.1 s), for the link points and spheres it
computes and does not use: the price of one compilation for both modes.

Compilation: only the shape-setting fields (``num_directions``, ``closing_steps``,
``bisection_steps``) are static (:func:`static_config`); the mode, the seed (it only draws the
directions on the host) and the other fields reach the search as arrays (:class:`SearchInputs`),
so changing them, the mode included, does not recompile. Units: metres, radians; frames: world
unless named.
"""

from __future__ import annotations

import time

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from gpis_jax import gpis as gp
from gpis_jax.precision import full_precision
from gpis_jax.safe_math import angle_between, safe_norm
from hands.kinematics import fingertip_frames, points_world, pose_fingertip_frames, pose_hand

from .attractors import first_crossing, min_norm_weights
from .config import BaselineConfig, PlannerConfig
from .grid import fingertip_standoff
from .planner import CONVERGED, MAX_STEPS, PlannerState, Problem
from .program_cache import cached_jit

APPROACH_SAMPLES = 32  # samples of the palm's approach line before the bisection of its first contact


def closing_directions(dof: int, config: BaselineConfig) -> np.ndarray:
    """Random unit directions in joint space (num_directions, dof), fixed seed."""
    rng = np.random.default_rng(config.seed)
    directions = rng.normal(size=(config.num_directions, dof))
    return directions / np.linalg.norm(directions, axis=1, keepdims=True)


class SearchInputs(NamedTuple):
    """The traced inputs of a search (arrays, built on the host by :func:`search_inputs`; the mode is
    one of their values, so both modes share one compilation): directions (D, dof); path_scale,
    path_offset (): the path parameter ``t = path_scale s + path_offset`` for ``s`` in [0, 1] (1, 0:
    from q*; 2, -1: opened first); max_depth () m, the farthest palm advance (0: the palm fixed);
    depth_count () int, the depths tried; penetration_tol () m (inf: no link check); balance_weight
    (): the weight of the balance in the later fingers' choice (0: the normal error alone)."""

    directions: jax.Array
    path_scale: jax.Array
    path_offset: jax.Array
    max_depth: jax.Array
    depth_count: jax.Array
    penetration_tol: jax.Array
    balance_weight: jax.Array


def search_inputs(hand, config: BaselineConfig, dtype) -> SearchInputs:
    """The :class:`SearchInputs` of ``config`` for ``hand``, in ``dtype`` (host side): ``"fixed"`` is
    the ``"search"`` machinery with one depth at the grid pose, paths from q* and no link check."""
    directions = jnp.asarray(closing_directions(hand.q_star.shape[0], config), dtype)
    if config.approach == "fixed":
        scale, offset, depth, count, tol, weight = 1.0, 0.0, 0.0, 1, np.inf, 0.0
    else:
        scale, offset, count, tol, weight = 2.0, -1.0, config.approach_steps, config.penetration_tol, config.balance_weight
        depth = config.approach_depth * fingertip_standoff(hand)
    return SearchInputs(directions=directions, path_scale=jnp.asarray(scale, dtype), path_offset=jnp.asarray(offset, dtype),
                        max_depth=jnp.asarray(depth, dtype), depth_count=jnp.asarray(count, jnp.int32),
                        penetration_tol=jnp.asarray(tol, dtype), balance_weight=jnp.asarray(weight, dtype))


class LinkGroups(NamedTuple):
    """Static split of the hand's link sample points (``Hand.link_point_*``, the points the sweep
    judges ``collision_free`` on; host numpy): finger_points, palm_points: their indices on finger
    bodies and on the palm (and the bodies welded to it); finger_mask (n, F) bool: finger point j
    lies on finger i; palm_xpos (Pp, 3) m, palm_xmat (Pp, 3, 3): the palm-frame body frames of the
    palm points (they do not move with q, so they are constants of the model)."""

    finger_points: np.ndarray
    palm_points: np.ndarray
    finger_mask: np.ndarray
    palm_xpos: np.ndarray
    palm_xmat: np.ndarray


def link_groups(hand) -> LinkGroups:
    """Which link points move with which finger (``hand.link_point_finger``), host side."""
    finger = np.asarray(hand.link_point_finger, int)
    finger_points, palm_points = np.nonzero(finger >= 0)[0], np.nonzero(finger < 0)[0]
    mask = finger[finger_points][None, :] == np.arange(hand.n_fingers)[:, None]
    data = mujoco.MjData(hand.mj_model)
    mujoco.mj_kinematics(hand.mj_model, data)  # the palm-frame body frames (the model's world is the palm frame)
    palm_bodies = np.asarray(hand.link_point_body, int)[palm_points]
    return LinkGroups(finger_points=finger_points, palm_points=palm_points, finger_mask=mask,
                      palm_xpos=data.xpos[palm_bodies].copy(), palm_xmat=data.xmat[palm_bodies].reshape(-1, 3, 3).copy())


def _depth_inside(gpis: gp.GPIS, points):
    """First-order depth (m, > 0: inside) ``-l p_max`` of world points (P, 3), as ``planners/clearance.py``."""
    return -jax.vmap(lambda x: gp.value(gpis, x))(points) * gpis.scale


def palm_contact_depth(problem: Problem, palm_pos, palm_rot, inputs: SearchInputs, config: BaselineConfig):
    """The palm's approach to contact (module docstring): the largest advance s (m) in
    [0, max_depth] along the approach axis before a palm point lies deeper than penetration_tol
    (max_depth if none does, 0 if one does at the grid pose)."""
    hand = problem.hand
    groups = link_groups(hand)
    dtype = palm_pos.dtype
    offsets = hand.link_point_offsets[groups.palm_points].astype(dtype)
    palm_frame = jnp.asarray(groups.palm_xpos, dtype) + jnp.einsum("pij,pj->pi", jnp.asarray(groups.palm_xmat, dtype), offsets)
    approach_world = palm_rot @ hand.approach_axis.astype(dtype)

    def clearance(t):  # (1,): > 0 while the palm advanced by t max_depth is clear
        world = palm_pos + t[0] * inputs.max_depth * approach_world + palm_frame @ palm_rot.T
        return (inputs.penetration_tol - jnp.max(_depth_inside(problem.gpis, world), initial=-jnp.inf))[None]

    found, lo, _, at_start = first_crossing(clearance, 1, APPROACH_SAMPLES, config.bisection_steps, dtype)
    share = jnp.where(found[0], lo[0], 1.0)
    return jnp.where(at_start[0] > 0, share, 0.0) * inputs.max_depth


class Candidates(NamedTuple):
    """Contacts at one palm pose, per finger (n,): q (dof,) the contact joints (each finger's part at
    its own contact), found (the tip crossed the surface from outside, and in ``"search"`` mode
    passed the link check), normal_error (rad; pi when not found), tips (n, 3) m, inward (n, 3) unit
    inward surface normals at the tips; sphere_centres (S, 3) m, the world self-collision sphere
    centres (each finger's at its contact); overlapping (n,): the finger's spheres overlap those of an
    earlier finger by more than ``penetration_tol`` (set by :func:`_best_per_finger`)."""

    q: jax.Array
    found: jax.Array
    normal_error: jax.Array
    tips: jax.Array
    inward: jax.Array
    sphere_centres: jax.Array
    overlapping: jax.Array


def _close_along(problem: Problem, palm_pos, palm_rot, direction, inputs: SearchInputs, config: BaselineConfig):
    """One closing direction (module docstring): the :class:`Candidates` of every finger.

    Each finger f moves along its own part of ``direction`` with its own parameter ``t[f]``: the
    fingers are independent chains, so one FK evaluates all of them at their own ``t``.
    """
    hand, gpis = problem.hand, problem.gpis
    finger_of_joint = np.asarray(hand.finger_of_joint)
    span = hand.q_upper - hand.q_lower

    def joints(s_fingers):  # s in [0, 1]: t = s ("fixed": exactly) or t = 2 s - 1, opened first ("search")
        t = inputs.path_scale * s_fingers + inputs.path_offset
        return jnp.clip(hand.q_star + t[finger_of_joint] * direction * span, hand.q_lower, hand.q_upper)

    def tip_values(s_fingers):
        tips, _ = fingertip_frames(hand, palm_pos, palm_rot, joints(s_fingers))
        return jax.vmap(lambda p: gp.value(gpis, p))(tips)

    crossed, _, s_contact, start_values = first_crossing(
        tip_values, hand.n_fingers, config.closing_steps, config.bisection_steps, palm_pos.dtype)
    found = crossed & (start_values > 0)  # a tip that starts inside has no candidate
    q_contact = joints(s_contact)
    pose = pose_hand(hand, palm_pos, palm_rot, q_contact)
    tips, tip_normals = pose_fingertip_frames(hand, pose)  # one FK serves the tips, link points and spheres
    # the link check: no point of the finger's links deeper than penetration_tol (inf: off)
    groups = link_groups(hand)
    finger_points = groups.finger_points
    depth = _depth_inside(gpis, points_world(pose, tuple(hand.link_point_body[k] for k in finger_points),
                                             hand.link_point_offsets[finger_points]))
    deepest = jnp.max(jnp.where(jnp.asarray(groups.finger_mask), depth[None, :], -jnp.inf), axis=1)
    found = found & (deepest <= inputs.penetration_tol)
    sphere_centres = points_world(pose, problem.spheres.body, problem.spheres.offset)  # as sphere_centres_world
    surface_normals = jax.vmap(lambda p: gp.surface(gpis, p)[1])(tips)
    normal_error = angle_between(tip_normals, -surface_normals)
    return Candidates(q=q_contact, found=found, normal_error=jnp.where(found, normal_error, jnp.pi),
                      tips=tips, inward=-surface_normals, sphere_centres=sphere_centres,
                      overlapping=jnp.zeros(hand.n_fingers, bool))


def _earlier_finger_pairs(spheres, finger: int):
    """Static (own, other) sphere indices of the checked pairs between ``finger``'s spheres and those
    of the fingers before it (palm pairs left out: its sphere cover bulges, see planners/clearance.py)."""
    of = np.asarray(spheres.finger, int)
    pairs = spheres.pair_index
    a, b = of[pairs[:, 0]], of[pairs[:, 1]]
    first, second = (a == finger) & (b >= 0) & (b < finger), (b == finger) & (a >= 0) & (a < finger)
    return (np.concatenate([pairs[first, 0], pairs[second, 1]]), np.concatenate([pairs[first, 1], pairs[second, 0]]))


def _best_per_finger(problem: Problem, candidates: Candidates, penetration_tol, balance_weight) -> Candidates:
    """Per finger, in finger order, its candidate (over the leading direction axis (D, ...)) of smallest
    score among those whose self-collision spheres keep clear (overlap <= ``penetration_tol``) of the
    fingers chosen before it, else the smallest overall, ``overlapping`` (module docstring). The
    score is the normal error for the first finger and ``(1 - w) error + w |sum_i n_i|`` for the
    others, ``w = balance_weight`` (``"fixed"``: w = 0 and ``penetration_tol = inf``, so every
    candidate is clear and the smallest normal error wins, as before)."""
    spheres = problem.spheres
    finger_of_sphere = np.asarray(spheres.finger, int)
    radius = jnp.asarray(spheres.radius, candidates.tips.dtype)
    centres = candidates.sphere_centres[0]  # (S, 3); the palm's do not depend on the direction
    best, overlapping = [], []
    for finger in range(candidates.found.shape[1]):  # static: n fingers
        own, other = _earlier_finger_pairs(spheres, finger)
        clear = jnp.ones(candidates.found.shape[0], bool)
        if own.size:
            gap = safe_norm(candidates.sphere_centres[:, own] - centres[other][None]) - radius[own] - radius[other]
            clear = jnp.min(gap, axis=1) >= -penetration_tol  # (D,)
        error = candidates.normal_error[:, finger]
        if finger > 0:  # "search": oppose the fingers chosen so far (|sum of unit inward normals|); "fixed": weight 0
            balance = safe_norm(pushed[None, :] + candidates.inward[:, finger])
            score = jnp.where(candidates.found[:, finger], (1.0 - balance_weight) * error + balance_weight * balance, jnp.pi)
        else:
            score = error
        any_clear = jnp.any(clear & candidates.found[:, finger])
        k = jnp.argmin(jnp.where(clear | ~any_clear, score, jnp.inf))  # no clear one: the best, overlapping
        pushed = (pushed if finger > 0 else 0.0) + jnp.where(candidates.found[k, finger], candidates.inward[k, finger], 0.0)
        mine = finger_of_sphere == finger
        centres = centres.at[mine].set(candidates.sphere_centres[k, mine])
        best.append(k)
        overlapping.append(~clear[k])
    best = jnp.stack(best)
    fingers = jnp.arange(best.shape[0])
    return Candidates(
        q=candidates.q[best[np.asarray(problem.hand.finger_of_joint)], jnp.arange(candidates.q.shape[1])],
        found=candidates.found[best, fingers], normal_error=candidates.normal_error[best, fingers],
        tips=candidates.tips[best, fingers], inward=candidates.inward[best, fingers], sphere_centres=centres,
        overlapping=jnp.stack(overlapping))


def _search_at(problem: Problem, palm_pos, palm_rot, inputs: SearchInputs, config: BaselineConfig) -> Candidates:
    """The closing search at ONE palm pose: per finger the best of its :class:`Candidates` over the directions."""
    candidates = jax.vmap(lambda d: _close_along(problem, palm_pos, palm_rot, d, inputs, config))(inputs.directions)
    return _best_per_finger(problem, candidates, inputs.penetration_tol, inputs.balance_weight)


def _depth_rank(grasp: Candidates, normal_tol):
    """The ranking keys of one depth's grasp (module docstring), most significant first."""
    missing = jnp.sum(~grasp.found)
    overlapping = jnp.sum(grasp.overlapping)
    balance = safe_norm(min_norm_weights(grasp.inward) @ grasp.inward)  # |m|, 0: the normals can balance
    beyond = jnp.sum(grasp.normal_error >= normal_tol)
    dtype = grasp.normal_error.dtype
    return tuple(jnp.asarray(key, dtype) for key in (missing, overlapping, balance, beyond, jnp.max(grasp.normal_error)))


def _lexically_less(keys, other):
    """Whether the key tuple ``keys`` ranks strictly before ``other`` (first key most significant)."""
    less = jnp.zeros((), bool)
    for a, b in reversed(list(zip(keys, other))):
        less = (a < b) | ((a == b) & less)
    return less


def baseline_search(problem: Problem, palm_pos, palm_rot, inputs: SearchInputs, config: BaselineConfig,
                    planner: PlannerConfig) -> PlannerState:
    """Search for ONE grid palm pose (palm_pos (3,) m, palm_rot (3, 3) palm to world). Returns a
    :class:`PlannerState`-shaped final state at the chosen depth: reason CONVERGED when every finger
    has an acceptable contact within ``normal_tol_deg``, else MAX_STEPS."""
    hand = problem.hand
    dtype = palm_pos.dtype
    normal_tol = jnp.deg2rad(planner.normal_tol_deg)
    approach_world = palm_rot @ hand.approach_axis.astype(dtype)
    contact = palm_contact_depth(problem, palm_pos, palm_rot, inputs, config)
    count = inputs.depth_count

    def at_depth(k, best):  # depth k of count, evenly from the grid pose (k = 0) to the palm's contact
        share = k.astype(dtype) / jnp.maximum(count - 1, 1).astype(dtype)
        palm = palm_pos + share * contact * approach_world
        grasp = _search_at(problem, palm, palm_rot, inputs, config)
        keys = _depth_rank(grasp, normal_tol)
        better = _lexically_less(keys, best[2])  # ties keep the shallower depth
        return jax.tree_util.tree_map(lambda new, old: jnp.where(better, new, old), (palm, grasp, keys), best)

    n = hand.n_fingers
    worst = (palm_pos, Candidates(
        q=hand.q_star.astype(dtype), found=jnp.zeros(n, bool), normal_error=jnp.full(n, jnp.pi, dtype),
        tips=jnp.zeros((n, 3), dtype), inward=jnp.zeros((n, 3), dtype),
        sphere_centres=jnp.zeros((problem.spheres.num_spheres, 3), dtype), overlapping=jnp.zeros(n, bool)),
             (jnp.full((), jnp.inf, dtype),) * 5)  # ranks after any grasp
    palm, grasp, _ = jax.lax.fori_loop(0, count, at_depth, worst)  # one depth at a time: bounded memory
    feasible = jnp.all(grasp.found & (grasp.normal_error < normal_tol))
    steps = (count * inputs.directions.shape[0] * config.closing_steps).astype(jnp.int32)
    return PlannerState(
        palm_pos=palm, palm_rot=palm_rot, q=grasp.q, attractors=grasp.tips, steps=steps, done=jnp.ones((), bool),
        reason=jnp.where(feasible, CONVERGED, MAX_STEPS).astype(jnp.int32),
        window_palm_pos=palm, window_q=grasp.q, window_attractors=grasp.tips,
        position_error=jnp.zeros(n, dtype), normal_error=grasp.normal_error,
        surface_error=jnp.zeros(n, dtype), best_residual=jnp.zeros((), dtype), best_step=steps,
    )


def _search_batch_fn(problem, palm_pos, palm_rot, inputs, config, planner):
    return jax.vmap(lambda p, r: baseline_search(problem, p, r, inputs, config, planner))(palm_pos, palm_rot)


# Module level; the shape-setting part of the BaselineConfig is static (static_config), the planner
# config (only its normal_tol_deg is used) a traced pytree, so other planner gains do not recompile.
_search_batch = cached_jit("baseline_search", _search_batch_fn, static_argnums=(4,))


def static_config(config: BaselineConfig) -> BaselineConfig:
    """The jit key of ``config``: only its shape-setting fields (``num_directions``, ``closing_steps``,
    ``bisection_steps``); the mode, the seed and the rest reach the search as :class:`SearchInputs`."""
    return BaselineConfig(num_directions=config.num_directions, closing_steps=config.closing_steps,
                          bisection_steps=config.bisection_steps)


@full_precision
def search(problem: Problem, palm_pos, palm_rot, config: BaselineConfig, planner: PlannerConfig, chunk: int = 50, progress=None,
           timing: dict | None = None):
    """The baseline for a batch of grid palm poses (B, 3), (B, 3, 3), in chunks of ``chunk`` poses.

    A short last chunk is padded with copies of its last pose (dropped again), so one batch shape
    compiles. ``config.seed`` only draws the directions on the host and the mode and the other
    fields are traced (:class:`SearchInputs`, :func:`static_config`), so none of them recompiles.
    ``timing``: a dict that receives ``compile_s`` (the first chunk's call, whole, when it compiled
    the search; else 0) and ``run_s`` (the rest), as :func:`planners.planner.plan` counts them.
    """
    dtype = problem.gpis.centre.dtype
    inputs = search_inputs(problem.hand, config, dtype)
    static = static_config(config)
    palm_pos, palm_rot = np.asarray(palm_pos), np.asarray(palm_rot)
    count = len(palm_pos)
    chunk = max(min(int(chunk), count), 1)
    parts, compile_s, started = [], 0.0, time.perf_counter()
    for start in range(0, count, chunk):
        rows = np.minimum(np.arange(start, start + chunk), count - 1)
        cached, call_started = _search_batch._cache_size(), time.perf_counter()
        found = _search_batch(problem, jnp.asarray(palm_pos[rows], dtype), jnp.asarray(palm_rot[rows], dtype),
                              inputs, static, planner)
        if _search_batch._cache_size() > cached:  # this call compiled: count it whole as compile time
            jax.block_until_ready(found)
            compile_s += time.perf_counter() - call_started
        parts.append(jax.tree_util.tree_map(lambda x: x[:min(chunk, count - start)], found))
        if progress is not None:
            progress(min(start + chunk, count), 0)
    found = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *parts)
    jax.block_until_ready(found)
    if timing is not None:
        timing.update(compile_s=compile_s, run_s=time.perf_counter() - started - compile_s)
    return found
