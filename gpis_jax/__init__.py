"""GPIS object model: kernels, fit/predict with derivatives, objects and surface sampling."""
