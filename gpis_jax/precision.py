"""Numeric precision in one place (part of the shared base): matmul precision and dtype casts.

On NVIDIA GPUs JAX's default float32 matmul precision is TF32 (a 10-bit mantissa): enough to move
fingertips by millimetres and to flip force-closure decisions. Two tools, one rule (full precision):

- :func:`full_precision`: a decorator for the planner's entry points; they trace their jitted
  functions inside it, so every matmul they contain (MJX kinematics included) runs in full
  float32/float64.
- :func:`matmul`: one product at full precision whatever the caller's context (the GPIS
  predictions, whose large weights of both signs cancel heavily, and the quality metric).

On CPUs neither changes anything. :func:`cast_floating` casts the floating leaves of a pytree.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

HIGHEST = jax.lax.Precision.HIGHEST


def full_precision(function):
    """Decorator: run ``function`` (and trace what it jits) with ``default_matmul_precision("highest")``."""
    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return function(*args, **kwargs)

    return wrapper


def matmul(a, b):
    """``a @ b`` at full float32/float64 precision."""
    return jnp.matmul(a, b, precision=HIGHEST)


def einsum(subscripts, *operands):
    """``jnp.einsum`` at full float32/float64 precision."""
    return jnp.einsum(subscripts, *operands, precision=HIGHEST)


def cast_floating(tree, dtype):
    """``tree`` with every floating array leaf (JAX or numpy) cast to ``dtype``; other leaves unchanged."""
    def cast(leaf):
        if isinstance(leaf, (jax.Array, np.ndarray, np.generic)) and jnp.issubdtype(leaf.dtype, jnp.floating):
            return jnp.asarray(leaf, dtype)
        return leaf

    return jax.tree_util.tree_map(cast, tree)
