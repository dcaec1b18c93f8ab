"""``gpis-grasp gpis``: fit an object's GPIS and write its fidelity report (JSON, PLY, PNG)."""

from __future__ import annotations

import dataclasses
import io
from typing import NamedTuple

from . import files
from . import gpis as gp
from .fidelity import fidelity_figure, fidelity_guard, zero_level_mesh
from .pipeline import fit_object

GPIS_FILES = ("gpis.json", "zero_level.ply", "gpis.png")


class GPISReport(NamedTuple):
    summary: dict
    model: gp.GPIS
    zero_mesh: object
    figure: object


def gpis_report(object_spec: str, config: gp.GPISConfig = gp.GPISConfig(), *, scale=None, resolution: int = 64,
                name: str | None = None) -> GPISReport:
    """Fit the GPIS of an object and measure it at ``config.fidelity_points`` held-out surface samples
    of the true object (:func:`~gpis_jax.fidelity.fidelity_guard`: warns on a poor fit)."""
    if isinstance(resolution, bool) or not isinstance(resolution, int) or not 8 <= resolution <= 512:
        from .errors import OptionError

        raise OptionError(f"gpis report: --resolution {resolution!r} must be an integer in [8, 512] "
                          "(marching-cubes grid size; default 64)")
    model, report, samples, source = fit_object(object_spec, config, scale=scale, name=name)
    zero_mesh = zero_level_mesh(model, resolution=resolution)
    summary = {
        "object": source.name,
        "source": str(source.source),
        "loader": {"path": source.loader_path, **(source.loader_report or {})},
        "fit": dataclasses.asdict(report),
        "fidelity": fidelity_guard(model, source, config),
        "zero_level": {"vertices": int(len(zero_mesh.vertices)), "faces": int(len(zero_mesh.faces)),
                       "watertight": bool(zero_mesh.is_watertight)},
        "config": dataclasses.asdict(config),
    }
    figure = fidelity_figure(source.mesh, zero_mesh, samples, title=f"{source.name}: mesh (left), GPIS (right)")
    return GPISReport(summary, model, zero_mesh, figure)


def write_gpis_report(report: GPISReport, out_dir, force: bool = False):
    out = files.check_writable(out_dir, GPIS_FILES, force)
    buffer = io.BytesIO()
    report.zero_mesh.export(buffer, file_type="ply")
    return files.write_all(out, {
        "gpis.json": files.json_bytes(report.summary),
        "zero_level.ply": buffer.getvalue(),
        "gpis.png": files.figure_bytes(report.figure),
    })
