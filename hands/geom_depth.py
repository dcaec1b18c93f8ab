"""How deep given points (the object's surface samples) lie inside the hand's link geoms.

The link sample points (:func:`hands.kinematics.link_points`) check the hand against the object
from the hand's side: a link point inside the object is a penetration. That misses an object
feature narrower than the points' spacing poking into a big flat geom between its points: the
built-in Dora palm box (111 x 147 x 162 mm) carries 64 points, about 4 cm apart, and a 400-pose
sweep of the mustard bottle had grasps with the bottle 15-28 mm inside the palm box and no palm
point inside the bottle. This module checks from the object's side: the exact signed distance of
each object point to each link geom, in the geom's frame.

Geoms: box, capsule, sphere and cylinder exactly; ellipsoid approximately (the radial scaling
``(|p / r| - 1) min(r)``, exact on its axes and never deeper than the truth); mesh geoms are not
checked here (their link points are their vertices). Frames: object points in the WORLD frame
(m); the hand at palm pose (palm_pos (3,) m, palm_rot (3, 3), world) and joint angles q (dof,)
rad; depths in metres, >= 0. Pure JAX, jittable and vmappable over poses.

:func:`geom_clearance` gives, per geom, the nearest of the points and the geom's outward distance
gradient there (the direction that point leaves the geom fastest): the planner's link-object
clearance task pushes the link away from it (``planners.clearance``), :func:`points_depth` judges.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from gpis_jax.safe_math import safe_norm, safe_normalize

from .collision import colliding_link_geoms
from .kinematics import Hand, HandPose, fingertip_mask, pose_hand

_CHECKED = (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE,
            mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_ELLIPSOID)


class LinkGeoms(NamedTuple):
    """The link geoms checked: geom ids (G,), MuJoCo geom types (G,) and sizes (G, 3) (host numpy,
    static)."""

    geom: tuple[int, ...]
    kind: tuple[int, ...]
    size: np.ndarray


def link_geoms(hand: Hand, *, tips: bool = False) -> LinkGeoms:
    """The colliding geoms of the hand's links that this module can check (module docstring); without
    ``tips`` those of the fingertip (distal) bodies are left out: their pads touch the object by
    design and have their own test."""
    model = hand.mj_model
    geoms = [g for g in colliding_link_geoms(model) if int(model.geom_type[g]) in _CHECKED]
    if not tips and geoms:
        is_tip = fingertip_mask(model, hand.tip_body_ids, [int(model.geom_bodyid[g]) for g in geoms])
        geoms = [g for g, tip in zip(geoms, is_tip) if not tip]
    return LinkGeoms(tuple(geoms), tuple(int(model.geom_type[g]) for g in geoms),
                     np.asarray(model.geom_size[geoms], float).reshape(-1, 3))


def geom_signed_distance(kind: int, size, local):
    """Signed distance (M,) of points ``local`` (M, 3) in a geom's frame to a geom of MuJoCo type
    ``kind`` and ``size`` (3,) (negative inside); finite derivatives everywhere (``safe_norm``)."""
    types = mujoco.mjtGeom
    if kind == types.mjGEOM_BOX:
        excess = jnp.abs(local) - size
        return safe_norm(jnp.maximum(excess, 0.0)) + jnp.minimum(jnp.max(excess, axis=-1), 0.0)
    if kind == types.mjGEOM_CAPSULE:
        axis_point = jnp.clip(local[:, 2], -size[1], size[1])
        return safe_norm(local - axis_point[:, None] * jnp.array([0.0, 0.0, 1.0], local.dtype)) - size[0]
    if kind == types.mjGEOM_SPHERE:
        return safe_norm(local) - size[0]
    if kind == types.mjGEOM_CYLINDER:
        excess = jnp.stack([safe_norm(local[:, :2]) - size[0], jnp.abs(local[:, 2]) - size[1]], -1)
        return safe_norm(jnp.maximum(excess, 0.0)) + jnp.minimum(jnp.max(excess, axis=-1), 0.0)
    return (safe_norm(local / size) - 1.0) * jnp.min(size)  # ellipsoid


class GeomClearance(NamedTuple):
    """Per checked geom (G,): ``distance`` the smallest signed distance of the points to it (m;
    negative: inside), ``point`` the index of that point, ``direction_palm`` (G, 3) the unit outward
    gradient of the geom's signed distance at it, in the PALM frame (moving the geom by ``-s
    direction_palm`` raises that point's distance by ``s``)."""

    distance: jax.Array
    point: jax.Array
    direction_palm: jax.Array


def geom_clearance(geoms: LinkGeoms, data, points_palm) -> GeomClearance:
    """:class:`GeomClearance` of ``points_palm`` (M, 3), PALM frame (m), against ``geoms`` placed by
    the MJX kinematics ``data`` of the hand (:func:`hands.kinematics.forward`, palm frame).

    The geoms of one MuJoCo type are measured together (``vmap`` over them: one traced distance
    function per type, not per geom, which keeps the planning step's program small), then put back in
    ``geoms`` order."""
    dtype = points_palm.dtype
    if not geoms.geom:
        return GeomClearance(jnp.zeros((0,), dtype), jnp.zeros((0,), jnp.int32), jnp.zeros((0, 3), dtype))
    kinds = np.asarray(geoms.kind)
    parts, order = [], []
    for kind in sorted(set(geoms.kind)):
        members = np.flatnonzero(kinds == kind)
        ids = np.asarray(geoms.geom)[members]
        sizes = jnp.asarray(geoms.size[members], dtype)
        rots = data.geom_xmat[ids]  # (Gk, 3, 3)
        offset = points_palm[None] - data.geom_xpos[ids][:, None, :]  # (Gk, M, 3)
        # x_local = R^T (x - c), as three broadcast products: elementwise work that fuses with the
        # distance below (with a batched 3 x 3 matrix product per geom this function took 27.7 instead of
        # 12.3 ms for 256 poses x 13 geoms x 256 points on the 2-core CPU)
        local = sum(offset[:, :, i, None] * rots[:, None, i, :] for i in range(3))
        distance = jax.vmap(lambda size, x, kind=kind: geom_signed_distance(kind, size, x))(sizes, local)  # (Gk, M)
        pick = jnp.argmin(distance, axis=1)
        nearest = jnp.take_along_axis(local, pick[:, None, None], axis=1)[:, 0]  # (Gk, 3)
        gradient = jax.vmap(jax.grad(lambda x, size, kind=kind: geom_signed_distance(kind, size, x[None])[0]))(nearest, sizes)
        direction = safe_normalize(jnp.einsum("gij,gj->gi", rots, gradient))  # unit also at ties (box edges, on an axis)
        parts.append((jnp.take_along_axis(distance, pick[:, None], axis=1)[:, 0], pick, direction))
        order.append(members)
    back = np.argsort(np.concatenate(order))  # from kind-grouped rows back to geoms order
    distance, pick, direction = (jnp.concatenate([part[k] for part in parts])[back] for k in range(3))
    return GeomClearance(distance, pick, direction)


def points_depth(hand: Hand, geoms: LinkGeoms, palm_pos, palm_rot, q, points):
    """Deepest penetration (m, >= 0) of any of ``points`` (M, 3), world frame, inside any of
    ``geoms`` with the hand at (palm_pos, palm_rot, q) (module docstring); 0 without geoms."""
    if not geoms.geom:
        return jnp.zeros((), jnp.asarray(points).dtype)
    return pose_points_depth(geoms, pose_hand(hand, palm_pos, palm_rot, q), points)


def pose_points_depth(geoms: LinkGeoms, pose: HandPose, points):
    """:func:`points_depth` with the hand's forward kinematics already done (``pose``, e.g. shared
    with the judge's fingertips and link points: one FK pass)."""
    if not geoms.geom:
        return jnp.zeros((), jnp.asarray(points).dtype)
    dtype = pose.data.geom_xpos.dtype
    points_palm = (jnp.asarray(points, dtype) - pose.palm_pos) @ pose.palm_rot
    return jnp.maximum(-jnp.min(geom_clearance(geoms, pose.data, points_palm).distance), 0.0)
