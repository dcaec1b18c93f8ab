"""GPIS object model: kernels, fit/predict with derivatives, objects and surface sampling.

Layering (checked by ``tests/test_imports.py``):
- the shared base, importable by every package: ``errors``, ``safe_math``, ``config``, ``files``,
  ``precision``; these import nothing else of the project;
- the object model (``kernels``, ``gpis``, ``samples``, ``objects``, ``pipeline``, ``fidelity``, ...),
  which never imports ``hands`` or ``planners``.
"""
