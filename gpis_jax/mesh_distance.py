"""Exact signed distance from points to an object mesh (penetration depth on the true surface).

The planner measures how deep hand-link sample points sit inside the object. The GPIS value
(first-order distance, fitted to ~60 samples) can be millimetres to centimetres off the real surface;
when the object came from a mesh, this module measures on the mesh itself.

What is computed, for query points ``p`` (metres, the mesh's frame):

.. math::  d(p) = s(p)\\,\\min_{x \\in M} \\lVert p - x \\rVert, \\qquad
           s(p) = \\begin{cases} -1 & w(p) > 1/2 \\\\ +1 & \\text{otherwise} \\end{cases}

- the magnitude is the exact Euclidean distance to the closest point of the triangles (faces, edges
  or vertices), in metres, to floating-point round-off;
- the sign is POSITIVE outside and NEGATIVE inside, the convention of the GPIS value ``l``;
- inside/outside is decided by the generalised winding number ``w(p)`` of the triangles (Jacobson
  et al. 2013): the signed solid angle they subtend at ``p`` over ``4 pi``. It is 1 inside and 0
  outside a closed, outward-wound mesh, and it degrades gracefully on meshes that are not
  watertight (holes, missing faces, triangle soups): ``w > 1/2`` means "mostly enclosed". Winding
  must be outward (as :func:`gpis_jax.objects.load_object` leaves it); a watertight mesh wound
  inward is rejected. Nested shells add up (a hollow ball's cavity has ``w = 0``: outside).

Library: libigl (PyPI ``libigl``, >= 2.6). Its ``AABB`` tree gives exact point-triangle
distances and is built ONCE per mesh (:class:`MeshDistance`); ``fast_winding_number`` (Barnes-Hut
tree, error ~1e-2 in ``w`` far from the mesh) gives the sign, and the exact ``winding_number``
re-decides the few points whose fast value lies near the threshold (``|w - 1/2| < 0.25``); the
winding-number tree is rebuilt on each call (libigl's Python API does not keep it for triangle
meshes; a few ms for the built-ins, ~50 ms at 80k triangles). It was
chosen over trimesh's ``proximity.signed_distance`` (20-100x slower, needs rtree), open3d (about
300 MB, float32 only, needs a system libusb, and its ray-parity sign breaks on open meshes) and
embree (ray queries only: no closest point, parity sign). libigl ships small (14 MB) manylinux wheels
for Python 3.11+ on x86_64 and aarch64, needs only NumPy and SciPy, and is maintained. Note: libigl's
own ``signed_distance(..., WINDING_NUMBER)`` is NOT used because it returns ``(1 - 2w) * distance``,
which is not the true distance when ``w`` is not exactly 0 or 1.

Speed (2 CPU cores, built-in meshes of 2k-6k triangles, 100k points half uniform in the bounding box,
half within 1 cm of the surface): about 0.3-0.7 s per 100k points, of which building the tree
is 5-15 ms (measured while other jobs shared the cores).

Everything here runs on the host with NumPy, outside traced code.
"""

from __future__ import annotations

import numpy as np
import trimesh

from gpis_jax.errors import MeshError, PointCloudError
from gpis_jax.samples import as_xyz_array, format_rows

try:
    import igl
except ImportError as e:  # pragma: no cover - the dependency is declared in pyproject.toml
    raise ImportError(
        "gpis_jax.mesh_distance needs libigl (pip install 'libigl>=2.6'); "
        f"importing it failed: {e}"
    ) from e

__all__ = ["INSIDE_WINDING", "MeshDistance", "mesh_signed_distance"]

INSIDE_WINDING = 0.5  # a point is inside where the generalised winding number exceeds this
_RECHECK_BAND = 0.25  # fast winding numbers within this of INSIDE_WINDING are recomputed exactly


def _as_trimesh(mesh, where: str) -> trimesh.Trimesh:
    """The ``trimesh.Trimesh`` in ``mesh`` (itself, or an ``ObjectSource``'s ``.mesh``)."""
    if not isinstance(mesh, trimesh.Trimesh) and hasattr(mesh, "is_cloud"):  # an ObjectSource
        if mesh.mesh is None:
            raise MeshError(
                f"{where}: object '{getattr(mesh, 'name', '?')}' is a point cloud; "
                "exact distance needs a mesh (use the GPIS distance for clouds)"
            )
        mesh = mesh.mesh
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshError(
            f"{where}: expected a trimesh.Trimesh or an ObjectSource with a mesh; got {type(mesh).__name__}"
        )
    return mesh


def _mesh_arrays(mesh: trimesh.Trimesh, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Validated contiguous copies ``(V (n, 3) float64, F (m, 3) int64)`` of the mesh."""
    vertices = np.array(mesh.vertices, dtype=np.float64, order="C")
    faces = np.array(mesh.faces, dtype=np.int64, order="C")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise MeshError(f"{where}: mesh has no triangles (faces shape {faces.shape}); need (m, 3), m >= 1")
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise MeshError(f"{where}: mesh vertices must have shape (n, 3), n >= 1; got {vertices.shape}")
    if not np.isfinite(vertices).all():
        rows = ", ".join(str(i) for i in np.flatnonzero(~np.isfinite(vertices).all(axis=1))[:10])
        raise MeshError(f"{where}: mesh vertices contain NaN/inf in rows [{rows}]")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(
            f"{where}: face indices must lie in [0, {len(vertices) - 1}]; got [{faces.min()}, {faces.max()}]"
        )
    tri = vertices[faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not (area2 > 0).any():
        raise MeshError(f"{where}: all {len(faces)} triangles have zero area")
    return vertices, faces


def _query_points(points, where: str) -> np.ndarray:
    """``points`` as a C-contiguous ``(N, 3)`` float64 array, checked finite."""
    p = as_xyz_array(points, "points", where)
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        raise PointCloudError(f"{where}: points contain NaN/inf in rows {format_rows(bad)}")
    return np.ascontiguousarray(p)


class MeshDistance:
    """Signed distance to one mesh, with the search tree built once and reused for every query.

    ``distance = MeshDistance(mesh); d = distance(points)``. See the module docstring for the
    definition; in short: exact Euclidean distance to the triangles, in metres, positive outside,
    negative inside, inside meaning generalised winding number > 1/2 (works on open meshes too).

    The mesh's vertices and faces are copied, so changing ``mesh`` afterwards has no effect.

    Args:
      mesh: a ``trimesh.Trimesh`` (metres, outward winding), or an ``ObjectSource`` from
        :func:`gpis_jax.objects.load_object` that holds one.
      name: used in error messages (default: the ObjectSource's name, else ``"mesh"``).

    Raises:
      MeshError: not a mesh, a point-cloud ObjectSource, no triangles, NaN/inf vertices, face
        indices out of range, only zero-area triangles, or a watertight mesh wound inward.

    Attributes:
      n_vertices, n_faces: sizes of the mesh.
      watertight: whether the mesh is closed (then the sign is the exact inside/outside).
    """

    def __init__(self, mesh, *, name: str | None = None):
        if name is None and not isinstance(mesh, trimesh.Trimesh):
            name = getattr(mesh, "name", None)
        where = f"MeshDistance('{name or 'mesh'}')"
        tm = _as_trimesh(mesh, where)
        vertices, faces = _mesh_arrays(tm, where)
        self.watertight = bool(tm.is_watertight)
        if self.watertight and tm.is_winding_consistent and tm.volume < 0:
            raise MeshError(
                f"{where}: mesh is wound inward (negative volume {tm.volume:.3g} m^3), so inside would read "
                "as outside; call mesh.invert() or load it with gpis_jax.objects.load_object"
            )
        vertices.setflags(write=False)
        faces.setflags(write=False)
        self._vertices, self._faces = vertices, faces
        self._low, self._high = vertices.min(axis=0), vertices.max(axis=0)  # bounding box (depth)
        self._tree = igl.AABB()
        self._tree.init(vertices, faces)
        self._where = where
        self.n_vertices, self.n_faces = len(vertices), len(faces)

    def __repr__(self) -> str:
        return (
            f"MeshDistance(n_vertices={self.n_vertices}, n_faces={self.n_faces}, "
            f"watertight={self.watertight})"
        )

    def unsigned(self, points) -> np.ndarray:
        """``(N,)`` exact distance (metres, >= 0) from ``(N, 3)`` points to the closest triangle."""
        return self._unsigned(_query_points(points, self._where))

    def winding_number(self, points) -> np.ndarray:
        """``(N,)`` generalised winding number at ``(N, 3)`` points (1 inside, 0 outside when closed).

        Fast (Barnes-Hut) values, accurate to about 1e-2; those within 0.25 of 1/2 are recomputed
        exactly, so the inside test ``w > 1/2`` matches the exact winding number.
        """
        return self._winding_number(_query_points(points, self._where))

    def closest(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(signed distance (N,), closest surface points (N, 3), outward normals there (N, 3))`` for
        ``(N, 3)`` query points (metres; the sign as :meth:`__call__`). The normal is that of the
        closest triangle (unit, outward by the mesh's winding), also where the closest point lies on
        an edge or vertex: what a fingertip touching the mesh there would press against (a
        zero-area closest triangle: the direction from the surface to the point, outward)."""
        p = _query_points(points, self._where)
        distance, faces, nearest = self._nearest(p)
        inside = self._inside(p)
        corners = self._vertices[self._faces[faces]]
        normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        # a zero-area triangle has no normal: the outward direction from the surface to the point instead
        away = np.where(inside[:, None], nearest - p, p - nearest)
        normals = np.where(np.linalg.norm(normals, axis=1, keepdims=True) > 0, normals, away)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        return np.where(inside, -distance, distance), nearest, normals

    def depth(self, points) -> np.ndarray:
        """``(N,)`` penetration depth in metres, ``max(-d, 0)`` of :meth:`__call__`: how deep each of
        ``(N, 3)`` points lies inside (0 outside). Only points within the mesh's bounding box are
        measured: outside the box every triangle lies on one side of a plane through the point, so
        the winding number is at most 1/2 there (outside, depth 0), on open meshes too. Hand link
        points around a grasped object are mostly outside it (the judge's penetration)."""
        p = _query_points(points, self._where)
        boxed = np.flatnonzero(np.all((p >= self._low) & (p <= self._high), axis=1))
        inside = boxed[self._inside(p[boxed])]
        depth = np.zeros(len(p))
        depth[inside] = self._unsigned(p[inside])
        return depth

    def _nearest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(distance (N,), closest triangle index (N,), closest point (N, 3))`` of the AABB tree."""
        if len(p) == 0:
            return np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        sq, faces, nearest = self._tree.squared_distance(self._vertices, self._faces, p)
        return (np.sqrt(np.maximum(np.asarray(sq, dtype=np.float64), 0.0)), np.asarray(faces, dtype=np.int64),
                np.asarray(nearest, dtype=np.float64).reshape(-1, 3))

    def _unsigned(self, p: np.ndarray) -> np.ndarray:
        return self._nearest(p)[0]

    def _inside(self, p: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: the inside test of the sign, ``w > 1/2``."""
        return self._winding_number(p) > INSIDE_WINDING

    def _winding_number(self, p: np.ndarray) -> np.ndarray:
        if len(p) == 0:
            return np.zeros(0)
        w = np.asarray(igl.fast_winding_number(self._vertices, self._faces, p), dtype=np.float64)
        near = np.flatnonzero(np.abs(w - INSIDE_WINDING) < _RECHECK_BAND)
        if len(near):
            exact = igl.winding_number(self._vertices, self._faces, np.ascontiguousarray(p[near]))
            w[near] = np.asarray(exact, dtype=np.float64)
        return w

    def __call__(self, points) -> np.ndarray:
        """``(N,)`` signed distance in metres: positive outside, negative inside (``w > 1/2``).

        Args:
          points: ``(N, 3)`` query points in the mesh's frame, metres; any real dtype (float32 is
            promoted to float64), finite.

        Raises:
          PointCloudError: points not of shape ``(N, 3)``, not numeric, or containing NaN/inf.
        """
        p = _query_points(points, self._where)
        distance = self._unsigned(p)
        return np.where(self._inside(p), -distance, distance)


def mesh_signed_distance(mesh, points) -> np.ndarray:
    """``(N,)`` signed distance (metres) from ``(N, 3)`` points to ``mesh``: + outside, - inside.

    A one-off convenience: it builds a :class:`MeshDistance` (search tree) each call. To query the
    same mesh repeatedly, build ``MeshDistance(mesh)`` once and call it. The magnitude is the exact
    distance to the triangles; the sign is the generalised-winding-number rule (inside where
    ``w > 1/2``), which also works on meshes that are not watertight.

    Args:
      mesh: a ``trimesh.Trimesh`` (metres, outward winding) or an ``ObjectSource`` with a mesh.
      points: ``(N, 3)`` finite query points, metres, same frame as the mesh; float32 accepted.

    Raises:
      MeshError: unusable mesh (see :class:`MeshDistance`).
      PointCloudError: bad points (shape, dtype, NaN/inf).
    """
    return MeshDistance(mesh)(points)
