"""Gradient-safe vector helpers and small geometric constructions (part of the shared base).

``jnp.linalg.norm`` has an undefined (NaN) derivative at the zero vector. These helpers use the
"double where" pattern so that values *and* derivatives of every order stay finite at zero: at
``x = 0`` the norm is 0 with derivative 0, and ``safe_normalize`` returns the zero vector.

The vector helpers take an array module ``xp`` (``jax.numpy`` by default, ``numpy`` for host-side
float64 references such as the Qhull quality), so one formula serves both.
"""

import jax.numpy as jnp
import numpy as np


def safe_norm(x, axis=-1, keepdims=False, xp=jnp):
    """Euclidean norm along ``axis`` with finite derivatives at ``x = 0`` (where it returns 0)."""
    squared = xp.sum(x * x, axis=axis, keepdims=keepdims)
    is_zero = squared == 0
    safe_squared = xp.where(is_zero, xp.ones_like(squared), squared)
    return xp.where(is_zero, xp.zeros_like(squared), xp.sqrt(safe_squared))


def safe_normalize(x, axis=-1, eps=0.0, xp=jnp):
    """``x / |x|`` along ``axis``; the zero vector (or ``|x| <= eps``) maps to the zero vector."""
    norm = safe_norm(x, axis=axis, keepdims=True, xp=xp)
    small = norm <= eps
    return xp.where(small, xp.zeros_like(x), x / xp.where(small, xp.ones_like(norm), norm))


def clip_norm(x, max_norm, axis=-1):
    """``x`` scaled down (never up) so that its norm along ``axis`` is at most ``max_norm``."""
    norm = safe_norm(x, axis=axis, keepdims=True)
    return x * jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-30))


def angle_between(unit_a, unit_b, xp=jnp):
    """Angle (rad) between unit vectors along the last axis: ``arccos(clip(a . b, -1, 1))``, (...,)."""
    return xp.arccos(xp.clip(xp.sum(unit_a * unit_b, axis=-1), -1.0, 1.0))


def skew(v):
    """The 3x3 cross-product matrix ``[v]_x`` with ``[v]_x w = v x w``. ``v``: (..., 3)."""
    zero = jnp.zeros_like(v[..., 0])
    return jnp.stack(
        [
            jnp.stack([zero, -v[..., 2], v[..., 1]], axis=-1),
            jnp.stack([v[..., 2], zero, -v[..., 0]], axis=-1),
            jnp.stack([-v[..., 1], v[..., 0], zero], axis=-1),
        ],
        axis=-2,
    )


def fibonacci_sphere(count: int) -> np.ndarray:
    """``count`` near-uniform unit vectors on the sphere (Fibonacci lattice), (count, 3) float64 numpy."""
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    azimuth = np.pi * (1.0 + 5.0**0.5) * k
    radius = np.sqrt(1.0 - z * z)
    return np.stack([radius * np.cos(azimuth), radius * np.sin(azimuth), z], axis=1)
