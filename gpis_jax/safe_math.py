"""Gradient-safe vector helpers.

``jnp.linalg.norm`` has an undefined (NaN) derivative at the zero vector. These helpers use the
"double where" pattern so that values *and* derivatives of every order stay finite at zero: at
``x = 0`` the norm is 0 with derivative 0, and ``safe_normalize`` returns the zero vector.
"""

import jax.numpy as jnp


def safe_norm(x, axis=-1, keepdims=False):
    """Euclidean norm along ``axis`` with finite derivatives at ``x = 0`` (where it returns 0)."""
    squared = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    is_zero = squared == 0
    safe_squared = jnp.where(is_zero, jnp.ones_like(squared), squared)
    return jnp.where(is_zero, jnp.zeros_like(squared), jnp.sqrt(safe_squared))


def safe_normalize(x, axis=-1, eps=0.0):
    """``x / |x|`` along ``axis``; the zero vector (or ``|x| <= eps``) maps to the zero vector."""
    norm = safe_norm(x, axis=axis, keepdims=True)
    small = norm <= eps
    return jnp.where(small, jnp.zeros_like(x), x / jnp.where(small, jnp.ones_like(norm), norm))


def clip_norm(x, max_norm, axis=-1):
    """``x`` scaled down (never up) so that its norm along ``axis`` is at most ``max_norm``."""
    norm = safe_norm(x, axis=axis, keepdims=True)
    return x * jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-30))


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
