"""Hand models: MJCF + TOML specs, MJX forward kinematics, the hand Jacobian J_k (Eq. 49-50), link points.

Layering (checked by ``tests/test_imports.py``): ``hands`` imports from ``gpis_jax`` only the shared
base (``errors``, ``safe_math``, ``config``, ``files``, ``precision``), never the object model
(``gpis``, ``kernels``, ``objects``, ``samples``, ...), and never ``planners``.
"""
