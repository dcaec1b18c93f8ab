"""How well a fitted GPIS reproduces its object: held-out errors, the fidelity guard, zero level set, a Fig. 2 picture.

Errors are measured at held-out surface samples of the true object (not the training points):
``|l|`` (dimensionless GP value; 0 on a perfect fit), its first-order distance equivalent
``|l| / |dl/dp|`` in millimetres of world units, and the angle between the GPIS normal and the
true outward normal in degrees. :func:`fidelity_guard` measures them at ``[gpis] fidelity_points``
held-out samples (the ``gpis`` command and every sweep) and warns when the means exceed
``fidelity_normal_deg`` or ``fidelity_distance_m``, or when more than ``fidelity_phantom_share`` of
the zero level's area lies farther than ``fidelity_phantom_m`` from the real surface (phantom
sheets, which held-out surface samples cannot see), suggesting more GPIS points (``--samples N``).
For a point cloud the held-out samples are a random subset of the cloud, training points possibly
among them, so the errors of a cloud's fit are optimistic.
"""

from __future__ import annotations

import functools
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

from . import gpis as gp
from .errors import PointCloudError
from .objects import dense_samples
from .precision import full_precision
from .safe_math import angle_between
from .samples import SurfaceSamples


@functools.lru_cache(maxsize=None)
def _vmapped(function):
    """``function(model, *point_arrays)`` jitted and vmapped over the arrays (compiled once per shape)."""
    return jax.jit(jax.vmap(lambda model, arrays: function(model, *arrays), in_axes=(None, 0)))


@full_precision
def _batched(function, model, *arrays, chunk=4096):
    """``function(model, *rows)`` for every row of ``arrays``, in chunks; host numpy outputs."""
    evaluate = _vmapped(function)
    outputs = [jax.tree_util.tree_map(np.asarray, evaluate(model, tuple(jnp.asarray(a[i:i + chunk]) for a in arrays)))
               for i in range(0, len(arrays[0]), chunk)]
    return jax.tree_util.tree_map(lambda *parts: np.concatenate(parts), *outputs)


def _point_errors(model: gp.GPIS, point, true_normal):
    """At ONE held-out surface point: ``(l, first-order distance (m), normal angle (rad))``."""
    surface = gp.surface_derivatives(model, point)
    return (surface.l, gp.first_order_distance(surface.l, surface.dl_dp),
            angle_between(surface.normal, true_normal))


def fidelity(model: gp.GPIS, held_out: SurfaceSamples) -> dict:
    """Error statistics of ``model`` at held-out surface samples (world units: metres -> mm)."""
    points = np.asarray(held_out.points, dtype=np.asarray(model.centre).dtype)
    normals = np.asarray(held_out.normals, dtype=points.dtype)
    errors = _batched(_point_errors, model, points, normals)
    value, distance_mm, angle = np.abs(errors[0]), 1e3 * np.abs(errors[1]), np.degrees(errors[2])
    return {
        "held_out_points": int(len(points)),
        "abs_l_mean": float(value.mean()), "abs_l_max": float(value.max()),
        "distance_mm_mean": float(distance_mm.mean()), "distance_mm_max": float(distance_mm.max()),
        "normal_error_deg_mean": float(angle.mean()), "normal_error_deg_max": float(angle.max()),
    }


PHANTOM_RESOLUTION = 48  # marching-cubes grid of the phantom check (about 0.5-1.5 s per object on 2 CPU cores)


def phantom_surface(model: gp.GPIS, source, phantom_m: float, resolution: int = PHANTOM_RESOLUTION, *,
                    mesh_distance=None) -> dict:
    """Where the GPIS zero level strays from the real object: the share of its area (marching cubes,
    ``resolution``^3) farther than ``phantom_m`` (m) from the object's surface (the mesh, exact
    distance; for a cloud, the nearest cloud point, which overstates the distance by up to half the
    cloud's spacing). Held-out surface samples cannot see such sheets (they lie on the real surface);
    a fingertip resting on one touches nothing. Returns ``phantom_area_share``, ``phantom_distance_mm_max``
    (the farthest zero-level triangle centre), ``zero_level_area_m2`` and ``phantom_m``.
    ``mesh_distance``: the source mesh's :class:`~gpis_jax.mesh_distance.MeshDistance` if the caller
    has one (else built here)."""
    try:
        zero = zero_level_mesh(model, resolution=resolution)
    except PointCloudError:  # no zero crossing at all: everything is off
        return {"phantom_area_share": 1.0, "phantom_distance_mm_max": None, "zero_level_area_m2": 0.0,
                "phantom_m": phantom_m}
    centres, areas = zero.triangles_center, zero.area_faces
    if source.mesh is not None:
        if mesh_distance is None:
            from .mesh_distance import MeshDistance

            mesh_distance = MeshDistance(source.mesh, name=source.name)
        distance = np.abs(mesh_distance(centres))
    else:
        from scipy.spatial import cKDTree

        distance, _ = cKDTree(np.asarray(source.points, float)).query(centres)
    total = float(areas.sum())
    share = float(areas[distance > phantom_m].sum() / total) if total > 0 else 1.0
    return {"phantom_area_share": share, "phantom_distance_mm_max": float(1e3 * distance.max()) if len(distance) else None,
            "zero_level_area_m2": total, "phantom_m": phantom_m}


def suggested_samples(num_samples: int) -> int:
    """The ``--samples`` the fidelity guard suggests after a poor fit with ``num_samples``: 2.5 times
    as many, rounded up to a multiple of 10 (60 -> 150)."""
    return int(math.ceil(2.5 * num_samples / 10.0) * 10)


def thin_wall_advice(config: gp.GPISConfig, *, interior_named: bool = False) -> str:
    """The part of the fidelity warning naming the ``[gpis]`` thin-wall options that ``config`` leaves
    off (``configs/thin_walls.toml`` sets them all), or "" when none is off; ``interior_named``: the
    warning already asks for ``interior = "medial"``."""
    advice = [text for off, text in (
        (config.sample_normal_weight == 0, "sample both sides: [gpis] sample_normal_weight = 0.1"),
        (config.interior != "medial" and not interior_named,
         'place the interior sample inside the wall: [gpis] interior = "medial"'),
        (config.normal_targets != "thickness", 'fit walls thinner than the sample spacing as such: '
                                               '[gpis] normal_targets = "thickness"'),
    ) if off]
    return f"; for thin walls also {'; '.join(advice)}; all of them: --config thin_walls" if advice else ""


def fidelity_guard(model: gp.GPIS, source, config: gp.GPISConfig = gp.GPISConfig(), *, warn: bool = True,
                   mesh_distance=None) -> dict:
    """Measure ``model`` at ``config.fidelity_points`` held-out surface samples of ``source`` and judge it.

    Args:
      model: the fitted GPIS (metres).
      source: the :class:`~gpis_jax.objects.ObjectSource` it was fitted to (the truth).
      config: its ``[gpis]`` config: ``num_samples`` (for the advice), ``fidelity_points``,
        ``fidelity_normal_deg`` (deg), ``fidelity_distance_m`` (m), ``fidelity_phantom_m`` (m) and
        ``fidelity_phantom_share``.
      warn: issue a ``UserWarning`` when a statistic exceeds its threshold.
      mesh_distance: the source mesh's ``MeshDistance`` for the phantom check, if the caller has one.

    Returns:
      The :func:`fidelity` statistics, the :func:`phantom_surface` ones, ``loader_path`` (how the object's outward side was found),
      ``thresholds`` (``normal_error_deg_mean``, ``distance_mm_mean``), ``within_thresholds``
      (bool), ``suggested_samples`` (an int when not within, else None) and ``warning`` (the
      message, or None): the ``gpis_fidelity`` block of ``results.json``.
    """
    stats = fidelity(model, dense_samples(source, count=config.fidelity_points))
    stats.update(phantom_surface(model, source, config.fidelity_phantom_m, mesh_distance=mesh_distance))
    limit_mm = 1e3 * config.fidelity_distance_m
    normal_bad = stats["normal_error_deg_mean"] > config.fidelity_normal_deg
    distance_bad = stats["distance_mm_mean"] > limit_mm
    phantom_bad = stats["phantom_area_share"] > config.fidelity_phantom_share
    within = not (normal_bad or distance_bad or phantom_bad)
    message = None
    if not within:
        excess = [f"mean normal error {stats['normal_error_deg_mean']:.1f} deg > {config.fidelity_normal_deg:g} deg"] if normal_bad else []
        excess += [f"mean distance {stats['distance_mm_mean']:.2f} mm > {limit_mm:g} mm"] if distance_bad else []
        excess += [f"{100 * stats['phantom_area_share']:.1f} % of its zero level lies more than "
                   f"{1e3 * config.fidelity_phantom_m:g} mm off the real surface (> {100 * config.fidelity_phantom_share:g} %)"
                   ] if phantom_bad else []
        phantom_advice = ('; for surface off the object, place the interior sample inside it: [gpis] interior = "medial"'
                          if phantom_bad and config.interior != "medial" else "")
        message = (f"GPIS of '{source.name}' fits its object poorly: {', '.join(excess)} ({stats['held_out_points']} "
                   f"held-out surface samples; loader path: {source.loader_path}); grasps planned on it may miss "
                   f"the real surface. Fit more GPIS points: --samples {suggested_samples(config.num_samples)} "
                   f"(now {config.num_samples}; [gpis] num_samples)"
                   + ('; place them where the fit errs: [gpis] sampling = "residual"' if config.sampling == "farthest" else "")
                   + phantom_advice
                   + thin_wall_advice(config, interior_named=bool(phantom_advice)))
        if warn:
            warnings.warn(message, stacklevel=2)
    return {**stats, "loader_path": source.loader_path,
            "thresholds": {"normal_error_deg_mean": config.fidelity_normal_deg, "distance_mm_mean": limit_mm,
                           "phantom_area_share": config.fidelity_phantom_share},
            "within_thresholds": within, "suggested_samples": None if within else suggested_samples(config.num_samples),
            "warning": message}


def zero_level_mesh(model: gp.GPIS, resolution: int = 64, padding: float = 0.15) -> trimesh.Trimesh:
    """The GPIS zero level set (marching cubes on a grid around the training surface), metres."""
    from skimage.measure import marching_cubes

    train = model.surface_x
    low, high = train.min(0) - padding, train.max(0) + padding
    axes = [np.linspace(low[i], high[i], resolution) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    world = grid * float(model.scale) + np.asarray(model.centre)
    values = _batched(gp.value, model, world.astype(np.asarray(model.centre).dtype))
    volume = values.reshape(resolution, resolution, resolution)
    if not (volume.min() < 0 < volume.max()):
        raise PointCloudError("the GPIS has no zero crossing in its bounding box: the fit did not produce a "
                              "surface (too few or degenerate samples?); try more --samples")
    spacing = [(high[i] - low[i]) / (resolution - 1) for i in range(3)]
    vertices, faces, _, _ = marching_cubes(volume, level=0.0, spacing=spacing)
    vertices = (vertices + low) * float(model.scale) + np.asarray(model.centre)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=True)
    mesh.fix_normals()
    return mesh


def fidelity_figure(object_mesh, zero_mesh, samples: SurfaceSamples, title: str = ""):
    """Fig. 2-like picture: the object mesh and the GPIS zero level side by side, training points marked."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    figure = plt.figure(figsize=(10, 5))
    meshes = [("object", object_mesh, "#b0b0b0"), ("GPIS zero level", zero_mesh, "#40c0d0")]
    points = np.asarray(samples.points)
    extent = np.ptp(points, axis=0).max() * 0.65
    middle = points.mean(0)
    for index, (name, mesh, colour) in enumerate(meshes, start=1):
        ax = figure.add_subplot(1, 2, index, projection="3d")
        if mesh is not None and len(mesh.faces):
            faces = mesh.vertices[mesh.faces]
            light = np.clip(mesh.face_normals @ np.array([0.3, -0.5, 0.8]), 0.15, 1.0)
            base = np.array(matplotlib.colors.to_rgb(colour))
            ax.add_collection3d(Poly3DCollection(faces, facecolors=light[:, None] * base, edgecolor="none", alpha=0.9))
        else:
            ax.text(*middle, "(point cloud: no mesh)")
        ax.scatter(*points.T, color="red", s=12, depthshade=False)
        for axis, centre in zip("xyz", middle):
            getattr(ax, f"set_{axis}lim")(centre - extent, centre + extent)
        ax.set_box_aspect((1, 1, 1))
        ax.set_title(name)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
    figure.suptitle(title)
    return figure
