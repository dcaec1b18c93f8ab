"""Full-precision matrix products at the jit edges.

On NVIDIA GPUs JAX's default float32 matmul precision is TF32 (a 10-bit mantissa): enough to move
fingertips by millimetres and to flip force-closure decisions. The planner's entry points trace
their jitted functions inside :func:`full_precision`, so every matmul they contain (MJX kinematics
included) runs in full float32/float64. On CPUs this changes nothing.
"""

import functools

import jax


def full_precision(function):
    """Decorator: run ``function`` (and trace what it jits) with ``default_matmul_precision("highest")``."""
    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return function(*args, **kwargs)

    return wrapper
