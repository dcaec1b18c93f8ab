"""Collision geometry of an object for physics: convex pieces of its mesh (issue 10, "Scene").

MuJoCo collides a mesh geom as its convex hull, so a concave object (the banana's bay, the mustard
bottle's neck) needs a convex decomposition to be touched where it really is. :func:`convex_pieces`
returns the pieces, in the mesh's own frame (the world frame of the planning run), metres:

* a convex object (mesh volume at least ``1 - convex_tolerance`` of its hull's volume, watertight):
  its convex hull, one piece;
* otherwise the approximate convex decomposition of CoACD (Wei et al., SIGGRAPH 2022; the
  maintained ``coacd`` package from PyPI) with ``coacd_threshold`` (concavity, the package's
  default 0.05) and at most ``coacd_max_hulls`` pieces, seeded. Results are cached on disk per mesh
  and parameters (``$GPIS_GRASP_CACHE`` or ``$XDG_CACHE_HOME/gpis-grasp``, default
  ``~/.cache/gpis-grasp``), so a sweep's second validation does not decompose again.

Point-cloud objects have no mesh; the caller passes the GPIS zero-level mesh instead
(:func:`gpis_jax.fidelity.zero_level_mesh`). Host side only (NumPy, trimesh).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np
import trimesh

from gpis_jax import files

CACHE_VERSION = 1  # bump when the decomposition call changes, so stale cache entries are not reused


class ConvexPieces(NamedTuple):
    """Convex pieces of an object: pieces [(vertices (k, 3) m, faces (f, 3) int), ...] in the mesh
    frame; method "hull" or "coacd"; hull_volume_share = mesh volume / hull volume (1 for convex)."""

    pieces: list
    method: str
    hull_volume_share: float


def cache_dir() -> Path:
    """Where decompositions are cached (module docstring)."""
    if os.environ.get("GPIS_GRASP_CACHE"):
        return Path(os.environ["GPIS_GRASP_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "gpis-grasp"


def _hull(mesh: trimesh.Trimesh):
    hull = mesh.convex_hull
    return np.asarray(hull.vertices, float), np.asarray(hull.faces, np.int64), float(hull.volume)


def _mesh_key(mesh: trimesh.Trimesh, threshold: float, max_hulls: int, seed: int) -> str:
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(np.round(mesh.vertices, 9), np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    digest.update(repr((CACHE_VERSION, float(threshold), int(max_hulls), int(seed))).encode())
    return digest.hexdigest()[:32]


def _coacd(mesh: trimesh.Trimesh, threshold: float, max_hulls: int, seed: int) -> list:
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32)),
                            threshold=threshold, max_convex_hull=max_hulls, seed=seed)
    return [(np.asarray(v, float), np.asarray(f, np.int64)) for v, f in parts if len(v) >= 4]


def convex_pieces(mesh: trimesh.Trimesh, *, convex_tolerance: float = 0.02, coacd_threshold: float = 0.05,
                  coacd_max_hulls: int = 16, coacd_seed: int = 0, use_cache: bool = True) -> ConvexPieces:
    """The convex pieces of ``mesh`` (metres) for collision (module docstring)."""
    hull_vertices, hull_faces, hull_volume = _hull(mesh)
    share = float(abs(mesh.volume) / hull_volume) if mesh.is_watertight and hull_volume > 0 else 0.0
    if share >= 1.0 - convex_tolerance:
        return ConvexPieces([(hull_vertices, hull_faces)], "hull", min(share, 1.0))
    path = cache_dir() / "coacd" / f"{_mesh_key(mesh, coacd_threshold, coacd_max_hulls, coacd_seed)}.npz"
    if use_cache and path.is_file():
        with np.load(path) as stored:
            count = int(stored["count"])
            pieces = [(stored[f"v{i}"], stored[f"f{i}"]) for i in range(count)]
        return ConvexPieces(pieces, "coacd", share)
    pieces = _coacd(mesh, coacd_threshold, coacd_max_hulls, coacd_seed)
    if not pieces:  # CoACD found nothing usable (a degenerate mesh): fall back to the hull
        return ConvexPieces([(hull_vertices, hull_faces)], "hull", share)
    if use_cache:
        arrays = {"count": np.array(len(pieces))}
        for i, (v, f) in enumerate(pieces):
            arrays[f"v{i}"], arrays[f"f{i}"] = v, f
        try:
            files.write_all(path.parent, {path.name: files.npz_bytes(arrays)})
        except OSError:  # a read-only home: decompose again next time
            pass
    return ConvexPieces(pieces, "coacd", share)
