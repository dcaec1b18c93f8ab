"""Procedural scan-like test objects: the hazards of real scanned meshes, generated in code.

Real object scans (YCB-style 16k-face meshes, photogrammetry, CAD exports) differ from the built-in
stand-ins in ways that break a naive loader: thin walls and cavities (a bowl, a mug), a handle (a
hole through the object), stray zero-volume sliver triangles, an origin far from the object and
millimetre units. This module builds such objects without shipping any third-party scan:

- :func:`thin_bowl` and :func:`mug`: signed distance functions (SDF, metres, NEGATIVE inside the
  material) of a thin-walled spherical bowl and of a mug with a handle, meshed by marching cubes
  (scikit-image) into one closed, outward-wound surface, like a scan's reconstruction;
- :func:`add_sliver_pairs`: the same mesh with zero-volume sliver pairs added (each a pair of
  triangles glued back to back on an edge of the surface, as scanning and remeshing leave them);
- :func:`off_centre`: the same mesh moved so that its origin lies far outside it;
- :func:`export_millimetres`: a mesh file written in millimetres.

Each shape is a :class:`ProceduralShape`: its ``name``, its ``mesh`` (metres, outward winding), its
``sdf`` (callable, ``(n, 3)`` metres -> ``(n,)`` metres) and the wall ``thickness`` (m). The SDF is
the independent truth the tests check normals against (its gradient is the outward normal of the
material); it is exact for the spherical shell and the cylinders, and a smooth (fillet) blend
elsewhere, so it is a true distance only away from the blends.

Frames: each shape stands on the ``z = 0`` plane, its axis of revolution along ``z`` through the
origin; the mug's handle sticks out toward ``+x``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np
import trimesh

from .errors import ConfigError, MeshError

__all__ = [
    "PROCEDURAL_SHAPES",
    "ProceduralShape",
    "thin_bowl",
    "mug",
    "procedural_shape",
    "add_sliver_pairs",
    "off_centre",
    "export_millimetres",
    "sdf_normals",
]

PROCEDURAL_SHAPES = ("bowl", "mug")


class ProceduralShape(NamedTuple):
    """A generated object: name, mesh (metres, closed, outward), sdf (metres, negative inside),
    thickness (the thinnest wall, metres)."""

    name: str
    mesh: trimesh.Trimesh
    sdf: Callable[[np.ndarray], np.ndarray]
    thickness: float


# ---------------------------------------------------------------------------------- SDF pieces


def _smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (a union with a fillet of size ``k``, metres); ``min`` for k = 0."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - 0.25 * k * h * h


def _smooth_max(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth maximum (an intersection with rounded edges of size ``k``)."""
    return -_smooth_min(-a, -b, k)


def _rounded_cylinder(p: np.ndarray, radius: float, z0: float, z1: float, rounding: float) -> np.ndarray:
    """SDF of a solid cylinder about the z axis, ``z`` in ``[z0, z1]``, edges rounded by ``rounding``."""
    rho = np.linalg.norm(p[:, :2], axis=1)
    half = 0.5 * (z1 - z0)
    dx = rho - (radius - rounding)
    dz = np.abs(p[:, 2] - 0.5 * (z0 + z1)) - (half - rounding)
    outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dz, 0.0))
    return np.minimum(np.maximum(dx, dz), 0.0) + outside - rounding


def sdf_normals(sdf: Callable[[np.ndarray], np.ndarray], points, step: float = 1e-5) -> np.ndarray:
    """Unit outward normals ``(n, 3)`` of an SDF at ``points`` ``(n, 3)`` (metres), by central differences."""
    p = np.asarray(points, float)
    grad = np.stack([sdf(p + step * e) - sdf(p - step * e) for e in np.eye(3)], axis=1)
    return grad / np.linalg.norm(grad, axis=1, keepdims=True)


def _marching_cubes(sdf, low, high, voxel: float, name: str) -> trimesh.Trimesh:
    """The zero level of ``sdf`` inside the box ``[low, high]`` (metres), as a closed outward mesh."""
    from skimage.measure import marching_cubes

    low = np.asarray(low, float) - 2 * voxel
    high = np.asarray(high, float) + 2 * voxel
    counts = np.ceil((high - low) / voxel).astype(int) + 1
    axes = [low[i] + voxel * np.arange(counts[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    volume = sdf(grid).reshape(counts)
    vertices, faces, _, _ = marching_cubes(volume, level=0.0, spacing=(voxel, voxel, voxel))
    mesh = trimesh.Trimesh(vertices + low, faces, process=True)
    mesh.update_faces(mesh.nondegenerate_faces(height=1e-12))
    mesh.remove_unreferenced_vertices()
    if mesh.volume < 0:
        mesh.invert()
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise MeshError(f"internal: the procedural {name} is not a closed outward surface at voxel {voxel}; a bug")
    return mesh


def _check_voxel(voxel: float, thickness: float) -> float:
    voxel = float(voxel)
    if not (np.isfinite(voxel) and 0 < voxel <= 0.5 * thickness):
        raise ConfigError(f"voxel must be in (0, {0.5 * thickness:g}] m (half the wall thickness); got {voxel}")
    return voxel


# ---------------------------------------------------------------------------------- shapes


def thin_bowl(voxel: float = 0.002, *, diameter: float = 0.16, height: float = 0.055,
              thickness: float = 0.004) -> ProceduralShape:
    """A thin-walled spherical bowl (like YCB 024), standing on ``z = 0``, axis along ``z``.

    A spherical shell (mid-surface radius ``R``, wall ``thickness``) cut by the rim plane ``z =
    height``; the cut is rounded with a fillet of half the wall thickness. ``R`` is chosen so that
    the rim's outer diameter is ``diameter``. All lengths in metres; ``voxel``: the marching-cubes
    grid step (at most half the wall). Defaults: 0.16 m across, 0.055 m high, 4 mm wall: about 44k
    triangles at the default voxel of 2 mm.
    """
    voxel = _check_voxel(voxel, thickness)
    outer_rim = 0.5 * diameter
    # outer radius Ro with centre at z = Ro: rim radius^2 = Ro^2 - (Ro - height)^2
    outer = (outer_rim**2 + height**2) / (2 * height)
    mid = outer - 0.5 * thickness
    centre = np.array([0.0, 0.0, outer])

    def sdf(points):
        p = np.asarray(points, float)
        shell = np.abs(np.linalg.norm(p - centre, axis=1) - mid) - 0.5 * thickness
        return _smooth_max(shell, p[:, 2] - height, 0.5 * thickness)

    mesh = _marching_cubes(sdf, [-outer_rim, -outer_rim, 0.0], [outer_rim, outer_rim, height], voxel, "bowl")
    return ProceduralShape("bowl", mesh, sdf, float(thickness))


def mug(voxel: float = 0.0015, *, radius: float = 0.04, height: float = 0.095, thickness: float = 0.004,
        bottom: float = 0.007) -> ProceduralShape:
    """A mug with a handle, standing on ``z = 0``, axis along ``z``, handle toward ``+x``.

    Body: a cylinder (``radius``, ``height``, outer edges rounded by 2 mm) with a cylindrical cavity
    (radius ``radius - thickness``, floor at ``bottom``, floor edge rounded by 3 mm; the rim rounded by a
    1.5 mm blend). Handle: a C-shaped half torus in the x-z plane (tube radius 5.5 mm, centre-line
    radius 28 mm, centred 12 mm outside the wall at half height), blended into the wall with a 3 mm
    fillet. Metres. About 63k triangles at the default voxel of 1.5 mm.
    """
    voxel = _check_voxel(voxel, thickness)
    handle_centre = np.array([radius + 0.012, 0.0, 0.5 * height])
    major, minor = 0.028, 0.0055

    def sdf(points):
        p = np.asarray(points, float)
        body = _rounded_cylinder(p, radius, 0.0, height, 0.002)
        q = p - handle_centre
        ring = np.hypot(np.hypot(q[:, 0], q[:, 2]) - major, q[:, 1]) - minor
        handle = np.maximum(ring, (radius - 0.5 * thickness) - p[:, 0])  # only the part outside the wall
        cavity = _rounded_cylinder(p, radius - thickness, bottom, height + 0.05, 0.003)
        return _smooth_max(_smooth_min(body, handle, 0.003), -cavity, 0.0015)

    reach = handle_centre[0] + major + minor
    mesh = _marching_cubes(sdf, [-radius, -radius, 0.0], [reach, radius, height], voxel, "mug")
    return ProceduralShape("mug", mesh, sdf, float(thickness))


def procedural_shape(name: str, voxel: float | None = None) -> ProceduralShape:
    """:func:`thin_bowl` (``"bowl"``) or :func:`mug` (``"mug"``) at their default sizes."""
    builders = {"bowl": thin_bowl, "mug": mug}
    if name not in builders:
        raise ConfigError(f"unknown procedural shape {name!r}; shapes: {', '.join(PROCEDURAL_SHAPES)}")
    return builders[name]() if voxel is None else builders[name](voxel)


# ---------------------------------------------------------------------------------- hazards


def add_sliver_pairs(mesh: trimesh.Trimesh, count: int = 24, seed: int = 0) -> trimesh.Trimesh:
    """``mesh`` with ``count`` zero-volume sliver pairs added, as scans carry them.

    Each pair is two triangles with the same three corners and opposite winding (back to back, so
    they enclose no volume), hinged on an edge ``(a, b)`` of a random surface face ``(a, b, c)``:
    half of them lie ON that face (third corner a new copy of ``c``: a double-sided duplicate of a
    surface triangle), the other half stick out of the surface as a fin (third corner 0.5 mm out
    along the face normal, from the edge's midpoint). The new corners are new vertices (as in a
    file), so a loader that merges coincident vertices sees edges shared by four faces: not
    watertight, with no open edge. The pairs are inserted at random places in the face list. Metres.
    """
    if int(count) != count or count < 0:
        raise ConfigError(f"add_sliver_pairs: count must be an integer >= 0; got {count}")
    rng = np.random.default_rng(seed)
    vertices = np.asarray(mesh.vertices, float)
    faces = np.asarray(mesh.faces)
    hosts = rng.choice(len(faces), size=int(count), replace=False)
    extra_vertices, pairs = [], []
    for index, face in enumerate(hosts):
        a, b, c = faces[face]
        if index % 2 == 0:
            corner = vertices[c]
        else:
            corner = 0.5 * (vertices[a] + vertices[b]) + 5e-4 * np.asarray(mesh.face_normals[face])
        new = len(vertices) + len(extra_vertices)
        extra_vertices.append(corner)
        pairs.append([[a, b, new], [b, a, new]])
    pairs = np.asarray(pairs, dtype=faces.dtype).reshape(-1, 3)
    at = np.sort(rng.integers(0, len(faces) + 1, size=len(pairs)))
    all_faces = np.insert(faces, at, pairs, axis=0)
    all_vertices = np.concatenate([vertices, np.asarray(extra_vertices, float).reshape(-1, 3)])
    return trimesh.Trimesh(all_vertices, all_faces, process=False)


def off_centre(mesh: trimesh.Trimesh, offset=(0.35, -0.2, 0.5)) -> trimesh.Trimesh:
    """A copy of ``mesh`` translated by ``offset`` (metres): its origin lies far outside the object."""
    moved = mesh.copy()
    moved.apply_translation(np.asarray(offset, float))
    return moved


def export_millimetres(mesh: trimesh.Trimesh, path) -> None:
    """Write ``mesh`` (metres) to ``path`` in millimetres (file type from the extension)."""
    scaled = mesh.copy()
    scaled.apply_scale(1000.0)
    scaled.export(str(path))
