"""SE(3) helpers for palm poses (positions in metres, rotations as 3x3 matrices, world frame).

A palm pose is the pair ``(palm_pos (3,), palm_rot (3, 3))`` mapping palm-frame coordinates to the
world frame: ``x_world = palm_pos + palm_rot @ x_palm``. A twist is ``V = [v, w]`` (linear first,
angular second, the paper's convention, Eq. 50): ``v`` is the world-frame velocity of the palm
origin and ``w`` the world-frame angular velocity. Integrating a twist for a unit time step gives
``palm_pos + v`` and ``expm([w]_x) @ palm_rot``: the origin moves along ``v`` and the frame turns
about an axis through the palm origin, so orientations stay orthonormal.
"""

import jax.numpy as jnp

from gpis_jax.safe_math import safe_norm, skew


def so3_exp(omega):
    """Rotation matrix ``expm([omega]_x)`` (Rodrigues), smooth and finite at ``omega = 0``.

    ``omega``: (3,) rotation vector in radians. Uses the Taylor series of ``sin(t)/t`` and
    ``(1 - cos t)/t^2`` below a small angle so that values and derivatives stay exact near zero.
    """
    theta = safe_norm(omega)
    small = theta < 1e-4
    theta_safe = jnp.where(small, 1.0, theta)
    theta2 = theta * theta
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta_safe) / theta_safe)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta_safe)) / theta_safe**2)
    k = skew(omega)
    return jnp.eye(3, dtype=omega.dtype) + a * k + b * (k @ k)


def integrate_palm_pose(palm_pos, palm_rot, twist, dt=1.0):
    """Palm pose after applying the world-frame twist ``[v, w]`` (6,) for ``dt``.

    Returns ``(palm_pos + v dt, so3_exp(w dt) @ palm_rot)``.
    """
    linear, angular = twist[:3], twist[3:]
    return palm_pos + dt * linear, so3_exp(dt * angular) @ palm_rot


def orthonormalize(rot):
    """Re-orthonormalise a near-rotation (3, 3) by Gram-Schmidt on its first two columns.

    Cheap enough for every integration step; removes the slow float drift of repeated products.
    """
    first = rot[:, 0] / safe_norm(rot[:, 0])
    second = rot[:, 1] - jnp.dot(first, rot[:, 1]) * first
    second = second / safe_norm(second)
    return jnp.stack([first, second, jnp.cross(first, second)], axis=1)


def look_at_rotation(approach_world, up_world, approach_axis_palm, up_axis_palm):
    """Rotation taking palm-frame axes to world directions.

    The palm-frame ``approach_axis_palm`` is mapped onto ``approach_world`` exactly; the palm-frame
    ``up_axis_palm`` (orthogonal to the approach axis) is mapped as close as possible to
    ``up_world``. All inputs are (3,) and need not be unit length; ``up_world`` must not be parallel
    to ``approach_world`` (callers pick a fallback).
    """
    def frame(a, u):
        a = a / safe_norm(a)
        u = u - jnp.dot(u, a) * a
        u = u / safe_norm(u)
        return jnp.stack([a, u, jnp.cross(a, u)], axis=1)  # columns

    world = frame(approach_world, up_world)
    palm = frame(approach_axis_palm, up_axis_palm)
    return world @ palm.T
