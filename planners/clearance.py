"""Clearance tasks of the IK: hand links keep out of the object and out of each other (beyond the paper).

The paper's IK (Eq. 21) moves only the fingertips; nothing keeps the other links out of the object
or the fingers out of each other. Here both become extra rows of the primary task, for ONE pose.

Geometry. Link-object: surface sample points of every colliding link geom
(:func:`hands.kinematics.sample_body_points`, about ``CLEARANCE_POINT_SPACING`` apart, a coarser set
than the evaluation's link points since every point costs one GPIS evaluation per step, and a finer
one, ``TIP_CLEARANCE_POINT_SPACING``, on the fingertip bodies). Points on
the fingertip (distal) bodies, whose pads are meant to touch, must only not sink deeper than
``-tip_clearance``; the other links keep ``link_clearance`` away. Link-link: the spheres of :mod:`hands.collision`, which
cover every colliding link geom. Frames: world; units: metres; velocities are per planning step,
like the rest of Eq. 21.

Link-object rows (one per hand body with points). Point k has the clearance ``d_k = sd(x_k)``, with
``sd`` the GPIS first-order signed distance (:func:`gpis_jax.gpis.signed_distance`) and the outward
unit normal ``n_k`` (the GP's gradient direction), and must keep ``c_k`` (``link_clearance``, or
``tip_clearance`` on a fingertip body). A body's row uses its point of largest violation
``c_k - d_k``, found by ranking the body's points by ``l`` looked up in the object's value lattice
(:mod:`gpis_jax.value_grid`, computed once per object; the exact mean at every point cost one kernel
term per training input and was 70 % of a planning step on the 2-core CPU, Allegro: 564 points) and
measured exactly (the posterior mean) at the point picked: ``n_k^T J_k U`` with ``J_k`` the (3, 6 + dof) point Jacobian
(:func:`hands.kinematics.points_and_jacobian`), asked to equal ``gain * (c_k - d_k)`` when the point
is closer than ``c_k`` (pushing it out) and 0 otherwise (no approach); the row's weight ramps from 0
at ``c_k + link_clearance`` to ``clearance_weight`` at ``c_k``, so rows switch on smoothly, and a
weight above 1 lets clearance win its least-squares compromise with the fingertip task.

Object-side candidates (beyond the link points). A feature of the object narrower than the link
points' spacing can poke into a big flat geom between its points (the Dora palm box, 111 x 147 x 162
mm, carries 24 clearance points; a mustard bottle's shoulder sat 15-28 mm inside it with no point in
the bottle). So the problem also carries ``object_points``: surface samples of the object itself
(``[planner] object_points``, area-weighted, world frame). For every non-fingertip link geom that
:mod:`hands.geom_depth` measures exactly (box, capsule, sphere, cylinder; ellipsoid approximately),
the nearest object point ``o`` has the signed distance ``s`` to the geom and the geom's outward
distance gradient ``g`` there (world); the link point that coincides with ``o`` has the Jacobian
``J_o``, and moving the link by ``-s'`` along ``g`` raises ``s`` by ``s'``, so its row is
``-g^T J_o U = gain * (link_clearance - s)``. A body's row is whichever of its candidates (its
worst link point by the GPIS, its geoms' nearest object points) has the largest violation, so the
row count, and the compiled IK, do not change.

Link-link rows (one per pair of fingers; the palm is left out, its sphere cover being too coarse). Among the checked sphere pairs (a, b) between the two groups the least clear one,
``d_ab = |c_a - c_b| - r_a - r_b``, gives the row ``u^T (J_a - J_b) U`` with ``u`` the unit vector
from b to a, asked to equal ``gain * (self_clearance - d_ab)`` or 0, weighted like the object rows.

Why stacked rows (a weighted least-squares task) rather than a null-space task or a QP: a null-space
task could not stop the fingertip task from pushing a link into the object, which is exactly the
failure being fixed; inactive rows are zero rows, which the damped inverse ignores (up to rounding), so a
pose that never comes near a collision moves as in the paper; and the least-squares
compromise between reaching and clearing needs no iterative solver inside the vmapped loop.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpis_jax import gpis as gp
from gpis_jax.safe_math import safe_norm, safe_normalize
from gpis_jax.value_grid import ValueGrid, grid_value
from hands.collision import SelfCollisionSpheres
from hands.geom_depth import geom_clearance, link_geoms
from hands.kinematics import (BodyPoints, body_fingers, fingertip_mask, points_jacobian, points_world, pose_hand,
                              sample_body_points)

from .config import PlannerConfig

CLEARANCE_POINT_SPACING = 0.02  # m between the link-object clearance points
CLEARANCE_POINTS_PER_GEOM = 24  # at most this many per geom
TIP_CLEARANCE_POINT_SPACING = 0.01  # m between the clearance points of the fingertip (distal) bodies
TIP_CLEARANCE_POINTS_PER_GEOM = 64  # at most this many per fingertip geom


def clearance_points(hand) -> BodyPoints:
    """The link-object clearance points of ``hand`` (module docstring), host side: every link's at
    ``CLEARANCE_POINT_SPACING``, the fingertip bodies' at the finer ``TIP_CLEARANCE_POINT_SPACING``
    (the pads touch the object, so their points decide how deep they sink; on the Dora pad, 63 x 30
    mm, the coarse set missed its side edges, which then sank 1-3 mm)."""
    links = sample_body_points(hand, CLEARANCE_POINT_SPACING, CLEARANCE_POINTS_PER_GEOM, fingertips=False)
    every = sample_body_points(hand, TIP_CLEARANCE_POINT_SPACING, TIP_CLEARANCE_POINTS_PER_GEOM)
    on_tip = fingertip_mask(hand.mj_model, hand.tip_body_ids, np.asarray(every.body))
    return BodyPoints(offset=np.concatenate([links.offset, every.offset[on_tip]]),
                      body=links.body + tuple(int(b) for b in np.asarray(every.body)[on_tip]))


class ClearanceLayout(NamedTuple):
    """Static index structure of the clearance rows (host numpy, built at trace time).

    object_groups: (G, P) bool, clearance point p lies on body group g; on_fingertip: (P,) bool, the
    point lies on a fingertip (distal) body. self_groups: (H, K) bool, checked sphere pair k joins
    finger pair h (finger pairs that have any checked pair). group_body: (G,) the body id of each
    object row. geoms: the non-fingertip link geoms checked against the object points
    (:func:`hands.geom_depth.link_geoms`, those on a body with a row), geom_body: (L,) the body id of
    each of them; group_finger: (G,) the finger index of each object row's body (-1: the palm).
    """

    object_groups: np.ndarray
    on_fingertip: np.ndarray
    self_groups: np.ndarray
    group_body: np.ndarray
    geoms: object
    geom_body: np.ndarray
    group_finger: np.ndarray

    @property
    def group_bodies(self) -> tuple:
        """The body id of each object row (static)."""
        return tuple(int(b) for b in self.group_body)


def clearance_layout(hand, points: BodyPoints, spheres: SelfCollisionSpheres) -> ClearanceLayout:
    """Which points form each link-object row and which sphere pairs each link-link row (host side)."""
    body = np.asarray(points.body)
    on_fingertip = fingertip_mask(hand.mj_model, hand.tip_body_ids, body)
    bodies = sorted(set(points.body))
    object_groups = np.array([body == b for b in bodies], bool).reshape(-1, len(body))
    finger = np.asarray(spheres.finger)
    pairs = spheres.pair_index
    # finger-finger groups only: the palm's box cover bulges 8-14 mm (hands.collision), so palm rows
    # would push at rest; palm-finger overlaps are still judged exactly by self_collision_free.
    pair_groups = {tuple(sorted((int(finger[a]), int(finger[b])))) for a, b in pairs if finger[a] >= 0 and finger[b] >= 0}
    self_groups = np.array(
        [[tuple(sorted((int(finger[a]), int(finger[b])))) == g for a, b in pairs] for g in sorted(pair_groups)],
        bool).reshape(len(pair_groups), len(pairs))
    geoms = link_geoms(hand)
    geom_body = [int(hand.mj_model.geom_bodyid[g]) for g in geoms.geom]
    kept = [k for k, b in enumerate(geom_body) if b in bodies]  # every colliding link geom carries points
    geoms = type(geoms)(tuple(geoms.geom[k] for k in kept), tuple(geoms.kind[k] for k in kept), geoms.size[kept])
    return ClearanceLayout(object_groups=object_groups, on_fingertip=on_fingertip, self_groups=self_groups,
                           group_body=np.asarray(bodies, int), geoms=geoms,
                           geom_body=np.asarray([geom_body[k] for k in kept], int),
                           group_finger=body_fingers(hand)[np.asarray(bodies, int)])


def _row_weight(violation, width):
    """0 at ``violation <= -width``, 1 at ``violation >= 0``, linear between (a smooth switch-on)."""
    return jnp.clip((violation + width) / jnp.maximum(width, 1e-9), 0.0, 1.0)


def _member_table(groups: np.ndarray):
    """Host side: ``(members (G, K) int, valid (G, K) bool)``, the indices of each group's members (rows
    of ``groups`` (G, M) bool) in ascending order, padded to the largest group's size K."""
    lists = [np.flatnonzero(row) for row in np.asarray(groups, bool)]
    width = max([len(members) for members in lists] + [1])
    members = np.zeros((len(lists), width), np.int32)
    valid = np.zeros((len(lists), width), bool)
    for g, indices in enumerate(lists):
        members[g, : len(indices)], valid[g, : len(indices)] = indices, True
    return members, valid


def _least_clear(distances, groups):
    """Per group (rows of ``groups`` (G, M) bool, static), the index of its smallest entry of ``distances``
    (M,) (the first of equals); reads only each group's own entries (a (G, K) table, K the largest group)."""
    members, valid = _member_table(groups)
    masked = jnp.where(jnp.asarray(valid), distances[members], jnp.inf)
    return jnp.asarray(members)[np.arange(len(members)), jnp.argmin(masked, axis=1)]


class ClearanceRows(NamedTuple):
    """Weighted rows of the clearance tasks: jacobian (R, 6 + dof), target (R,) per step, and the
    violations they act on (required minus actual clearance, m; > 0: too close), object (G,) per
    body and self (H,) per finger pair (for diagnostics and tests); finger_blocked (n,) bool: some
    body of finger k (its fingertip body included) is closer to the object than it must be, i.e.
    has an object row with violation > 0 (all False with the link-object task off)."""

    jacobian: jax.Array
    target: jax.Array
    object_violation: jax.Array
    self_violation: jax.Array
    finger_blocked: jax.Array


def _object_side(hand, layout: ClearanceLayout, pose, object_points, link_clearance):
    """Per object row (G,): the violation ``link_clearance - s`` of its geoms' nearest object point
    (-inf for a body without a checked geom) and that candidate's row ``-g^T J_o`` (G, 6 + dof)
    (module docstring, "Object-side candidates")."""
    data = pose.data
    points_palm = (object_points - pose.palm_pos) @ pose.palm_rot
    near = geom_clearance(layout.geoms, data, points_palm)
    body = layout.geom_body
    # the link point at the object point, in its body's frame: offset = R_b^T (o_palm - x_b)
    offset = jnp.einsum("lji,lj->li", data.xmat[body], points_palm[near.point] - data.xpos[body])
    direction = near.direction_palm @ pose.palm_rot.T  # world
    row = -jnp.einsum("li,lij->lj", direction, points_jacobian(hand, pose, body, offset))
    on_row = layout.group_body[:, None] == body[None, :]  # (G, L): geom l lies on the body of row g
    violation = jnp.where(jnp.asarray(on_row), (link_clearance - near.distance)[None, :], -jnp.inf)
    pick = jnp.argmax(violation, axis=1)
    return jnp.take_along_axis(violation, pick[:, None], axis=1)[:, 0], row[pick]


def clearance_rows(hand, points: BodyPoints, spheres: SelfCollisionSpheres, gpis: gp.GPIS, palm_pos, palm_rot, q,
                   config: PlannerConfig, object_points=None, pose=None, value_grid: ValueGrid | None = None) -> ClearanceRows:
    """The link-object and link-link rows (module docstring) for ONE pose; zero rows when inactive.
    ``object_points`` (M, 3), world frame, m: the object's surface samples of the object-side
    candidates (None or M = 0: link points alone). ``pose``: the
    :class:`hands.kinematics.HandPose` at (palm_pos, palm_rot, q) when the caller already has it
    (the planning step: one forward-kinematics pass), else computed here. ``value_grid``: the
    object's :class:`gpis_jax.value_grid.ValueGrid`, which ranks the points (module docstring,
    "Geometry"); None: the exact posterior mean at every point (one kernel term per training input each)."""
    layout = clearance_layout(hand, points, spheres)
    pose = pose_hand(hand, palm_pos, palm_rot, q) if pose is None else pose
    dtype = pose.palm_pos.dtype
    rows, targets = [], []

    object_violation = jnp.zeros((0,), dtype)
    fingers = len(hand.finger_names)
    finger_blocked = jnp.zeros((fingers,), bool)
    if config.enabled("collision_gain") and len(points.body):
        positions = points_world(pose, points.body, points.offset)
        # Pick each body's worst point by the cheap value l (scaled to metres by p_max, which is
        # what |dl/dp| is on the surface), then take the exact first-order distance and normal there.
        if value_grid is None:
            values = jax.vmap(lambda x: gp.value(gpis, x))(positions) * gpis.scale
        else:
            values = jax.vmap(lambda x: grid_value(value_grid, gpis, x))(positions) * gpis.scale
        required = jnp.where(jnp.asarray(layout.on_fingertip), config.tip_clearance, config.link_clearance)
        pick = _least_clear(values - required, layout.object_groups)
        means = jax.vmap(lambda x: gp.mean(gpis, x))(positions[pick])  # (G, 4)
        distance = jax.vmap(gp.first_order_distance)(means[:, 0], means[:, 1:] / gpis.scale)  # as gp.signed_distance
        object_violation = required[pick] - distance
        normal = safe_normalize(means[:, 1:])
        offsets = jnp.asarray(points.offset, dtype)[pick]
        row = jnp.einsum("gi,gij->gj", normal, points_jacobian(hand, pose, layout.group_bodies, offsets))
        if object_points is not None and object_points.shape[0] and layout.geoms.geom:
            side_violation, side_row = _object_side(hand, layout, pose, jnp.asarray(object_points, dtype),
                                                    config.link_clearance)
            use = side_violation > object_violation
            object_violation = jnp.where(use, side_violation, object_violation)
            row = jnp.where(use[:, None], side_row, row)
        owner = np.asarray(layout.group_finger)[None, :] == np.arange(fingers)[:, None]  # (n, G)
        finger_blocked = jnp.any(jnp.asarray(owner) & (object_violation[None, :] > 0), axis=1)
        weight = config.clearance_weight * _row_weight(object_violation, config.link_clearance)
        rows.append(weight[:, None] * row)
        targets.append(weight * config.collision_gain * jnp.maximum(object_violation, 0.0))

    self_violation = jnp.zeros((0,), dtype)
    if config.enabled("self_collision_gain") and layout.self_groups.shape[0]:
        centres = points_world(pose, spheres.body, spheres.offset)
        radius = jnp.asarray(spheres.radius, dtype)
        pairs = spheres.pair_index
        offset = centres[pairs[:, 0]] - centres[pairs[:, 1]]
        gap = safe_norm(offset)
        distance = gap - radius[pairs[:, 0]] - radius[pairs[:, 1]]
        pick = _least_clear(distance, layout.self_groups)
        self_violation = config.self_clearance - distance[pick]
        direction = safe_normalize(offset[pick])
        chosen = jnp.asarray(pairs)[pick]  # (H, 2) sphere indices
        ends = chosen.reshape(-1)  # the picked pairs' spheres: their Jacobians alone
        jacobians = points_jacobian(hand, pose, jnp.asarray(spheres.body)[ends],
                                    jnp.asarray(spheres.offset, dtype)[ends]).reshape(chosen.shape + (3, -1))
        relative = jacobians[:, 0] - jacobians[:, 1]  # (H, 3, 6 + dof)
        row = jnp.einsum("hi,hij->hj", direction, relative)
        weight = config.clearance_weight * _row_weight(self_violation, config.self_clearance)
        rows.append(weight[:, None] * row)
        targets.append(weight * config.self_collision_gain * jnp.maximum(self_violation, 0.0))

    width = 6 + q.shape[0]
    if not rows:
        return ClearanceRows(jnp.zeros((0, width), dtype), jnp.zeros((0,), dtype), object_violation, self_violation,
                             finger_blocked)
    return ClearanceRows(jnp.concatenate(rows), jnp.concatenate(targets), object_violation, self_violation, finger_blocked)
