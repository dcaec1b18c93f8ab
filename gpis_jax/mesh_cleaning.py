"""Mesh cleaning before sampling: what scanned meshes carry that is not surface.

Scans and exports often hold, besides the object's surface: coincident duplicate vertices (texture
seams), faces that repeat a vertex (collapsed edges), stray zero-area faces hanging off an edge,
zero-volume *sliver pairs* (two triangles with the same corners glued back to back, often on a
surface triangle or as a fin on an edge: every edge they touch is then shared by four faces, so the
mesh is "not watertight" although no edge is open), repeated copies of a face, and debris: tiny or
flat closed pieces. :func:`clean_mesh` removes them, in this order:

1. merge vertices at the same position (trimesh ``merge_vertices``, exact to 1e-8 m);
2. drop faces that repeat a vertex index, and zero-area faces (height below 1e-9 of the
   bounding-box diagonal) that hang off the surface (one of their edges is open or shared by more
   than two faces); a zero-area face inside a manifold neighbourhood is kept, since removing it would
   crack the surface (it carries no area, so sampling never lands on it);
3. resolve faces with the same three corners by their net orientation: a back-to-back pair cancels
   (both removed: a sliver), copies with the same orientation count once. (``igl.resolve_duplicated_faces``
   drops every copy of a face repeated twice with the same orientation, which would open a hole, so
   the rule is applied here with NumPy);
4. drop unreferenced vertices, then whole connected pieces (vertex-connected) that are debris: area
   below 1e-9 of the total, or closed with a volume below 1e-6 ``A^{3/2}`` (a flat double-sided
   piece); with ``components="largest"`` only the piece of largest area is kept.

Faces that survive keep their winding (orientation is :mod:`gpis_jax.orientation`'s job); the
result is put in a canonical order (vertices sorted by position, faces by their vertices), so the
same surface gives the same samples whatever order a file lists it in (OBJ or STL, with or without
slivers). Units are those of the mesh (metres after ``scale``).
Host-side NumPy/SciPy/trimesh.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .errors import ConfigError, MeshError

__all__ = ["COMPONENT_MODES", "CleaningReport", "clean_mesh", "edge_counts", "vertex_components"]

COMPONENT_MODES = ("all", "largest")
_DEGENERATE_HEIGHT = 1e-9  # x bounding-box diagonal: faces lower than this have zero area
_DEBRIS_AREA = 1e-9  # x total area: smaller connected pieces are dropped
_FLAT_VOLUME = 1e-6  # x area^(3/2): closed pieces enclosing less are dropped (double-sided flats)


@dataclasses.dataclass(frozen=True)
class CleaningReport:
    """What :func:`clean_mesh` removed (counts) and what is left (JSON-friendly)."""

    faces_in: int
    faces_out: int
    merged_vertices: int = 0
    degenerate_faces: int = 0  # faces repeating a vertex, or zero-area faces hanging off the surface
    sliver_faces: int = 0  # faces of back-to-back pairs (same corners, opposite winding)
    duplicate_faces: int = 0  # further copies of a face with the same winding
    debris_components: int = 0  # tiny or zero-volume connected pieces
    other_components: int = 0  # pieces dropped by components="largest"
    components: int = 1  # connected pieces kept

    @property
    def changed(self) -> bool:
        """True when any face was removed."""
        return self.faces_out != self.faces_in

    def describe(self) -> str:
        """One clause for a warning, e.g. ``removed 48 sliver faces (back-to-back pairs)``."""
        parts = [(self.sliver_faces, "sliver faces (back-to-back pairs)"),
                 (self.degenerate_faces, "degenerate faces"), (self.duplicate_faces, "duplicate faces"),
                 (self.debris_components, "debris pieces (tiny or zero-volume)"),
                 (self.other_components, "pieces other than the largest")]
        said = [f"{count} {what}" for count, what in parts if count]
        return ("removed " + ", ".join(said)) if said else "nothing removed"


def edge_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges of ``faces`` ``(F, 3)``: ``(edges (E, 2) sorted rows, counts (E,), inverse (3F,))``.

    ``inverse[3 f + k]`` is the edge of face ``f`` from corner ``k`` to corner ``k + 1``; a count of
    1 is an open (boundary) edge, 2 a manifold edge, more a non-manifold one.
    """
    directed = np.asarray(faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    edges, inverse, counts = np.unique(np.sort(directed, axis=1), axis=0, return_inverse=True, return_counts=True)
    return edges, counts, inverse.reshape(-1)


def vertex_components(faces: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """Connected pieces of a mesh (faces sharing a vertex are connected): ``(count, label per face)``."""
    faces = np.asarray(faces)
    rows = np.concatenate([faces[:, 0], faces[:, 1]])
    cols = np.concatenate([faces[:, 1], faces[:, 2]])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_vertices, n_vertices))
    _, labels = connected_components(graph, directed=False)
    _, compact = np.unique(labels[faces[:, 0]], return_inverse=True)
    return int(compact.max()) + 1 if len(faces) else 0, compact


def _orientation_parity(faces: np.ndarray) -> np.ndarray:
    """+1 where a face's corner order is an even permutation of its sorted corners, else -1."""
    a, b, c = faces.T
    inversions = (a > b).astype(int) + (a > c) + (b > c)
    return np.where(inversions % 2 == 0, 1, -1)


def _resolve_repeats(faces: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Keep-mask of faces after resolving repeated corner sets by net orientation; (mask, slivers, duplicates)."""
    keep = np.ones(len(faces), dtype=bool)
    _, group, size = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True, return_counts=True)
    group = group.reshape(-1)
    repeated = size[group] > 1
    if not repeated.any():
        return keep, 0, 0
    parity = _orientation_parity(faces)
    net = np.bincount(group, weights=parity, minlength=len(size)).astype(int)
    slivers = duplicates = 0
    for g in np.unique(group[repeated]):
        members = np.flatnonzero(group == g)
        keep[members] = False
        if net[g] != 0:  # the surplus orientation counts once: the first face of that orientation
            keep[members[parity[members] == np.sign(net[g])][0]] = True
        removed_pairs = (len(members) - abs(net[g])) // 2
        slivers += 2 * removed_pairs
        duplicates += len(members) - 2 * removed_pairs - (1 if net[g] != 0 else 0)
    return keep, slivers, duplicates


def _closed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    tri = vertices[faces] - vertices[faces].reshape(-1, 3).mean(axis=0)
    return float(np.einsum("fi,fi->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0)


def _canonical(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """The mesh of the referenced vertices in a canonical order: vertices sorted by position (x, then
    y, then z), each face rotated to start at its lowest vertex (winding kept), faces sorted."""
    used = np.unique(faces)
    order = used[np.lexsort(vertices[used].T[::-1])]
    new_index = np.empty(len(vertices), dtype=np.int64)
    new_index[order] = np.arange(len(order))
    faces = new_index[faces]
    shift = np.argmin(faces, axis=1)
    faces = np.take_along_axis(faces, (shift[:, None] + np.arange(3)) % 3, axis=1)
    faces = faces[np.lexsort(faces.T[::-1])]
    return trimesh.Trimesh(vertices[order], faces, process=False)


def clean_mesh(mesh: trimesh.Trimesh, *, components: str = "all", where: str = "mesh") -> tuple[trimesh.Trimesh, CleaningReport]:
    """Remove what is not surface (module docstring): returns ``(cleaned mesh, CleaningReport)``.

    Args:
      mesh: any triangle mesh (not modified).
      components: ``"all"`` keeps every non-debris connected piece; ``"largest"`` only the one of
        largest area (e.g. a scan with a separate turntable fragment).
      where: names the mesh in error messages (a file path).

    Raises:
      MeshError: no faces, non-finite vertex coordinates, or nothing of positive area left.
      ConfigError: ``components`` not one of :data:`COMPONENT_MODES`.
    """
    if components not in COMPONENT_MODES:
        raise ConfigError(f"components must be one of {COMPONENT_MODES}; got {components!r}")
    faces_in = int(len(mesh.faces))
    if faces_in == 0:
        raise MeshError(f"{where}: mesh has no faces")
    work = trimesh.Trimesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces), process=False)
    if not np.isfinite(work.vertices).all():
        raise MeshError(f"{where}: mesh vertices contain NaN/inf")
    n_vertices = len(work.vertices)
    work.merge_vertices()
    merged = n_vertices - len(work.vertices)
    vertices, faces = np.asarray(work.vertices, float), np.asarray(work.faces)

    # 2. degenerate faces
    repeats = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    faces = faces[~repeats]
    tri = vertices[faces]
    lengths = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2)
    double_area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    diagonal = float(np.linalg.norm(np.ptp(vertices, axis=0))) if len(vertices) else 0.0
    flat = double_area <= _DEGENERATE_HEIGHT * diagonal * np.maximum(lengths.max(axis=1), 1e-300)
    if flat.any():
        _, counts, inverse = edge_counts(faces)
        hanging = (counts[inverse].reshape(-1, 3) != 2).any(axis=1)
        drop = flat & hanging
        faces = faces[~drop]
    else:
        drop = flat
    degenerate = int(repeats.sum() + drop.sum())

    # 3. repeated corner sets
    keep, slivers, duplicates = _resolve_repeats(faces)
    faces = faces[keep]
    if len(faces) == 0:
        raise MeshError(f"{where}: no faces of positive area remain after cleaning (all degenerate or sliver pairs)")

    # 4. pieces
    count, label = vertex_components(faces, len(vertices))
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    piece_area = np.bincount(label, weights=area, minlength=count)
    total = float(piece_area.sum())
    if not total > 0:
        raise MeshError(f"{where}: mesh has no faces of positive area")
    debris = piece_area <= _DEBRIS_AREA * total
    _, counts, inverse = edge_counts(faces)
    open_face = (counts[inverse].reshape(-1, 3) == 1).any(axis=1)
    for piece in np.flatnonzero(~debris):
        members = label == piece
        if not open_face[members].any():  # closed piece: drop it when it encloses (almost) nothing
            volume = abs(_closed_volume(vertices, faces[members]))
            debris[piece] = volume <= _FLAT_VOLUME * piece_area[piece] ** 1.5
    if debris.all():
        raise MeshError(f"{where}: no faces of positive area remain after cleaning (only debris pieces)")
    kept = ~debris
    other = 0
    if components == "largest":
        largest = np.flatnonzero(kept)[np.argmax(piece_area[kept])]
        other = int(kept.sum()) - 1
        kept = np.zeros_like(kept)
        kept[largest] = True
    cleaned = _canonical(vertices, faces[kept[label]])
    report = CleaningReport(faces_in=faces_in, faces_out=int(len(cleaned.faces)), merged_vertices=int(merged),
                            degenerate_faces=degenerate, sliver_faces=int(slivers), duplicate_faces=int(duplicates),
                            debris_components=int(debris.sum()), other_components=other,
                            components=int(kept.sum()))
    return cleaned, report
