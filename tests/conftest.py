"""Test setup: float64 on for the derivative checks (float32 paths cast explicitly)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("GPIS_GRASP_NO_CACHE", "1")  # CLI tests leave no compile cache in the user's home

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)


import pytest  # noqa: E402

_COMPILES: list = []  # one entry per XLA backend compilation in this test process
jax.monitoring.register_event_duration_secs_listener(
    lambda name, seconds, **_: _COMPILES.append(seconds) if name == "/jax/core/compile/backend_compile_duration" else None)


def _compiles_during(function, *args, **kwargs):
    """``(output, number of XLA compilations while running it)``."""
    before = len(_COMPILES)
    output = jax.block_until_ready(function(*args, **kwargs))
    return output, len(_COMPILES) - before


@pytest.fixture
def compiles_during():
    """``compiles_during(function, *args, **kwargs) -> (output, XLA compilations while it ran)``."""
    return _compiles_during
