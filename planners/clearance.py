"""Clearance tasks of the IK: hand links keep out of the object and out of each other (beyond the paper).

The paper's IK (Eq. 21) moves only the fingertips; nothing keeps the other links out of the object
or the fingers out of each other. Here both become extra rows of the primary task, for ONE pose.

Geometry. Link-object: surface sample points of every colliding link geom except the fingertip
(distal) bodies, whose pads are meant to touch (:func:`hands.kinematics.sample_body_points`, about
``CLEARANCE_POINT_SPACING`` apart; a coarser set than the evaluation's link points, since every
point costs one GPIS evaluation per step). Link-link: the spheres of :mod:`hands.collision`, which
cover every colliding link geom. Frames: world; units: metres; velocities are per planning step,
like the rest of Eq. 21.

Link-object rows (one per hand body with points). Point k has the clearance ``d_k = sd(x_k)``, with
``sd`` the GPIS first-order signed distance (:func:`gpis_jax.gpis.signed_distance`) and the outward
unit normal ``n_k`` (the GP's gradient direction). A body's row uses its least-clear point:
``n_k^T J_k U`` with ``J_k`` the (3, 6 + dof) point Jacobian (:func:`hands.kinematics.points_and_jacobian`),
asked to equal ``gain * (clearance - d_k)`` when the point is closer than ``clearance`` (pushing it
out) and 0 otherwise (no approach); the row's weight ramps from 0 at ``2 * clearance`` to 1 at
``clearance``, so rows switch on smoothly.

Link-link rows (one per pair of fingers; the palm is left out, its sphere cover being too coarse). Among the checked sphere pairs (a, b) between the two groups the least clear one,
``d_ab = |c_a - c_b| - r_a - r_b``, gives the row ``u^T (J_a - J_b) U`` with ``u`` the unit vector
from b to a, asked to equal ``gain * (self_clearance - d_ab)`` or 0, weighted like the object rows.

Why stacked rows (a weighted least-squares task) rather than a null-space task or a QP: a null-space
task could not stop the fingertip task from pushing a link into the object, which is exactly the
failure being fixed; inactive rows are zero rows, which the damped inverse ignores exactly, so a
pose that never comes near a collision moves exactly as in the paper; and the least-squares
compromise between reaching and clearing needs no iterative solver inside the vmapped loop.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpis_jax import gpis as gp
from gpis_jax.safe_math import safe_norm, safe_normalize
from hands.collision import SelfCollisionSpheres
from hands.kinematics import BodyPoints, points_and_jacobian, sample_body_points

from .config import PlannerConfig

CLEARANCE_POINT_SPACING = 0.02  # m between the link-object clearance points
CLEARANCE_POINTS_PER_GEOM = 24  # at most this many per geom


def clearance_points(hand) -> BodyPoints:
    """The link-object clearance points of ``hand`` (module docstring), host side."""
    return sample_body_points(hand, CLEARANCE_POINT_SPACING, CLEARANCE_POINTS_PER_GEOM, fingertips=False)


class ClearanceLayout(NamedTuple):
    """Static index structure of the clearance rows (host numpy, built at trace time).

    object_groups: (G, P) bool, clearance point p lies on body group g. self_groups: (H, K) bool,
    checked sphere pair k joins hand group pair h (finger/palm pairs that have any checked pair).
    """

    object_groups: np.ndarray
    self_groups: np.ndarray


def clearance_layout(points: BodyPoints, spheres: SelfCollisionSpheres) -> ClearanceLayout:
    """Which points form each link-object row and which sphere pairs each link-link row (host side)."""
    body = np.asarray(points.body)
    object_groups = np.array([body == b for b in sorted(set(points.body))], bool).reshape(-1, len(body))
    finger = np.asarray(spheres.finger)
    pairs = spheres.pair_index
    # finger-finger groups only: the palm's box cover bulges 8-14 mm (hands.collision), so palm rows
    # would push at rest; palm-finger overlaps are still judged exactly by self_collision_free.
    pair_groups = {tuple(sorted((int(finger[a]), int(finger[b])))) for a, b in pairs if finger[a] >= 0 and finger[b] >= 0}
    self_groups = np.array(
        [[tuple(sorted((int(finger[a]), int(finger[b])))) == g for a, b in pairs] for g in sorted(pair_groups)],
        bool).reshape(len(pair_groups), len(pairs))
    return ClearanceLayout(object_groups=object_groups, self_groups=self_groups)


def _row_weight(distance, clearance):
    """0 beyond ``2 clearance``, 1 within ``clearance``, linear between (a smooth switch-on)."""
    return jnp.clip((2.0 * clearance - distance) / jnp.maximum(clearance, 1e-9), 0.0, 1.0)


def _least_clear(distances, groups):
    """Per group (rows of ``groups`` (G, M) bool), the index of its smallest entry of ``distances`` (M,)."""
    masked = jnp.where(jnp.asarray(groups), distances[None, :], jnp.inf)
    return jnp.argmin(masked, axis=1)


class ClearanceRows(NamedTuple):
    """Weighted rows of the clearance tasks: jacobian (R, 6 + dof), target (R,) per step, and the
    clearances they act on, object (G,) and self (H,) in metres (for diagnostics and tests)."""

    jacobian: jax.Array
    target: jax.Array
    object_clearance: jax.Array
    self_clearance: jax.Array


def clearance_rows(hand, points: BodyPoints, spheres: SelfCollisionSpheres, gpis: gp.GPIS, palm_pos, palm_rot, q,
                   config: PlannerConfig) -> ClearanceRows:
    """The link-object and link-link rows (module docstring) for ONE pose; zero rows when inactive."""
    layout = clearance_layout(points, spheres)
    count = len(points.body)
    positions, jacobians = points_and_jacobian(hand, palm_pos, palm_rot, q, points.body + spheres.body,
                                               jnp.concatenate([jnp.asarray(points.offset), jnp.asarray(spheres.offset)]))
    dtype = positions.dtype
    rows, targets = [], []

    object_clearance = jnp.zeros((0,), dtype)
    if config.collision_gain > 0 and count:
        means = jax.vmap(lambda x: gp.mean(gpis, x))(positions[:count])  # (P, 4)
        distance = jax.vmap(gp.first_order_distance)(means[:, 0], means[:, 1:] / gpis.scale)  # as gp.signed_distance
        pick = _least_clear(distance, layout.object_groups)
        object_clearance = distance[pick]
        normal = safe_normalize(means[pick, 1:])
        row = jnp.einsum("gi,gij->gj", normal, jacobians[pick])
        weight = _row_weight(object_clearance, config.link_clearance)
        rows.append(weight[:, None] * row)
        targets.append(weight * config.collision_gain * jnp.maximum(config.link_clearance - object_clearance, 0.0))

    self_clearance = jnp.zeros((0,), dtype)
    if config.self_collision_gain > 0 and layout.self_groups.shape[0]:
        centres, jacobians = positions[count:], jacobians[count:]
        radius = jnp.asarray(spheres.radius, dtype)
        pairs = spheres.pair_index
        offset = centres[pairs[:, 0]] - centres[pairs[:, 1]]
        gap = safe_norm(offset)
        distance = gap - radius[pairs[:, 0]] - radius[pairs[:, 1]]
        pick = _least_clear(distance, layout.self_groups)
        self_clearance = distance[pick]
        direction = safe_normalize(offset[pick])
        chosen = jnp.asarray(pairs)[pick]  # (H, 2) sphere indices
        relative = jacobians[chosen[:, 0]] - jacobians[chosen[:, 1]]  # (H, 3, 6 + dof)
        row = jnp.einsum("hi,hij->hj", direction, relative)
        weight = _row_weight(self_clearance, config.self_clearance)
        rows.append(weight[:, None] * row)
        targets.append(weight * config.self_collision_gain * jnp.maximum(config.self_clearance - self_clearance, 0.0))

    width = 6 + q.shape[0]
    if not rows:
        return ClearanceRows(jnp.zeros((0, width), dtype), jnp.zeros((0,), dtype), object_clearance, self_clearance)
    return ClearanceRows(jnp.concatenate(rows), jnp.concatenate(targets), object_clearance, self_clearance)
