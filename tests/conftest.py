"""Test setup: float64 on for the derivative checks (float32 paths cast explicitly)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("GPIS_GRASP_NO_CACHE", "1")  # CLI tests leave no compile cache in the user's home

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
