"""From an object spec to a fitted GPIS: load (mesh or cloud) -> sample (Sec. III-B2, or residual rounds) -> fit (Eq. 5-12).

The one home of that chain: the sweep, the ``gpis`` report, the tables and the notebook all call
:func:`fit_object`, so they fit the same model from the same config.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import gpis as gp
from .mesh_distance import MeshDistance
from .objects import candidate_pool, load_object, pool_size, sample_surface
from .residual_samples import residual_samples
from .samples import SurfaceSamples


class FittedObject(NamedTuple):
    """An object and its GPIS. model: :class:`~gpis_jax.gpis.GPIS` (float64 under x64, else float32);
    report: :class:`~gpis_jax.gpis.FitReport`; samples: the surface samples it was fitted to
    (metres, outward normals); source: the loaded object (``name``, ``source``, ``mesh`` or None)."""

    model: gp.GPIS
    report: gp.FitReport
    samples: SurfaceSamples
    source: object


def inside_test(source, config: gp.GPISConfig = gp.GPISConfig()):
    """The signed distance (points (k, 3) m -> (k,) m, negative inside) that ``interior = "medial"``
    and ``normal_targets = "thickness"`` judge inside by: the mesh's exact one
    (:class:`~gpis_jax.mesh_distance.MeshDistance`), or for a cloud the one of all its points
    (:func:`~gpis_jax.gpis.cloud_signed_distance`; far denser than the training samples, so thin walls
    are resolved); None when neither option is on."""
    if config.interior != "medial" and config.normal_targets != "thickness":
        return None
    if source.mesh is None:
        return gp.cloud_signed_distance(source.points, source.normals)
    return MeshDistance(source.mesh, name=source.name)


def training_samples(source, config: gp.GPISConfig = gp.GPISConfig(), *, signed_distance=None) -> SurfaceSamples:
    """The ``config.num_samples`` surface samples the GPIS of ``source`` is fitted to, by
    ``config.sampling``: ``"farthest"`` (the paper's even spread, :func:`~gpis_jax.objects.sample_surface`)
    or ``"residual"`` (:func:`~gpis_jax.residual_samples.residual_samples`, fitted with
    ``signed_distance`` as the final fit will be), both from the same candidate pool and seed."""
    if config.sampling == "farthest":
        return sample_surface(source, count=config.num_samples, seed=config.sample_seed,
                              normal_weight=config.sample_normal_weight)
    points, normals = candidate_pool(source, config.num_samples, config.sample_seed)
    cap = pool_size(config.num_samples)
    if len(points) > cap:  # a large cloud: score a seeded random subset each round, as a mesh's pool
        keep = np.sort(np.random.default_rng(config.sample_seed).choice(len(points), cap, replace=False))
        points, normals = points[keep], normals[keep]
    return residual_samples(points, normals, config.num_samples, config, seed=config.sample_seed,
                            signed_distance=signed_distance, where=f"surface samples of '{source.name}'")


def fit_object(object_spec, config: gp.GPISConfig = gp.GPISConfig(), *, scale: float | None = None,
               name: str | None = None) -> FittedObject:
    """Load ``object_spec`` (a built-in name or a mesh/cloud path; ``name`` overrides the name it goes
    by, ``config.mesh_components`` picks the mesh pieces kept), sample ``config.num_samples`` surface
    points with ``config.sample_seed`` and fit the GPIS (``interior = "medial"`` and ``normal_targets =
    "thickness"`` judge inside by :func:`inside_test`; errors: see ``load_object``, ``fit``). An object
    that looks like millimetres (``scale`` None, largest extent > 2 m) is refused here, not merely
    warned about: a grasp plan on it would be meaningless (pass ``scale=0.001``, or ``scale=1``)."""
    source = load_object(object_spec, scale=scale, name=name, components=config.mesh_components, unit_check="error")
    inside = inside_test(source, config)
    samples = training_samples(source, config, signed_distance=inside)
    model, report = gp.fit(samples.points, samples.normals, config, where=source.name, signed_distance=inside)
    return FittedObject(model, report, samples, source)
