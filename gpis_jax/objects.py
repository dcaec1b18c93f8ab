"""Objects to grasp: built-in stand-ins, loading meshes and clouds, and surface sampling (Sec. III-B2).

The paper fits its GPIS to 60 points sampled from the surface of a known object, with outward normals
(Eq. 7-8), and evaluates on the teacan, the YCB mustard bottle (006) and the YCB banana (011). This
module provides:

- built-in stand-ins for those three objects (plus a sphere and a box for tests), as watertight
  trimesh meshes in METRES, centred on their bounding-box centre; they are approximations built from
  lofted rings and surfaces of revolution, not the scanned YCB meshes;
- :func:`load_object`: a built-in name, a mesh file (OBJ, STL, PLY, OFF, GLB/GLTF) or a raw point cloud
  (PLY, NPY, NPZ), with unit handling (``scale``) and clear errors;
- :func:`sample_surface`: the training set (about ``count`` evenly spread points, farthest-point
  subsampled from dense area-weighted samples) and :func:`dense_samples`: held-out evaluation points.

Normals of mesh samples are smooth (Phong) normals: barycentric interpolation of per-corner normals,
renormalised. Built-ins carry exact vertex normals of the surface they discretise (so sphere samples
have exactly radial normals); loaded meshes get crease-aware corner normals (faces meeting at more
than :data:`CREASE_ANGLE` are not averaged, so flat faces of a box keep their exact face normal).
Loaded meshes are cleaned (:func:`gpis_jax.mesh_cleaning.clean_mesh`: duplicate vertices, degenerate
faces, back-to-back sliver pairs, debris pieces) and wound outward
(:func:`gpis_jax.orientation.orient_mesh`: the mesh's own winding when it is consistent, closed or
not, else visibility from outside) before sampling; ``ObjectSource.loader_path`` says which.
Objects are named after the file stem, or the nearest folder above it when the stem is generic
(:data:`GENERIC_NAMES`: ``.../025_mug/google_16k/textured.obj`` is ``025_mug``), unless a name is given.

Everything here runs on the host with NumPy, before any tracing.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from gpis_jax.errors import ConfigError, MeshError, PointCloudError
from gpis_jax.mesh_cleaning import COMPONENT_MODES, clean_mesh
from gpis_jax.orientation import orient_mesh
from gpis_jax.samples import (
    SurfaceSamples,
    estimate_normals,
    farthest_point_subsample,
    validate_samples,
)

__all__ = [
    "BUILTIN_OBJECTS",
    "CREASE_ANGLE",
    "MESH_EXTENSIONS",
    "CLOUD_EXTENSIONS",
    "SUPPORTED_EXTENSIONS",
    "GENERIC_NAMES",
    "ObjectSource",
    "object_name",
    "make_object",
    "load_object",
    "sample_surface",
    "dense_samples",
]

BUILTIN_OBJECTS: tuple[str, ...] = ("teacan", "mustard_bottle", "banana", "sphere", "box")
CREASE_ANGLE = np.radians(30.0)  # radians; sharper edges keep separate normals on either side
MESH_EXTENSIONS: tuple[str, ...] = (".glb", ".gltf", ".obj", ".off", ".ply", ".stl")
CLOUD_EXTENSIONS: tuple[str, ...] = (".npy", ".npz", ".ply")  # .ply: a PLY without faces
SUPPORTED_EXTENSIONS: tuple[str, ...] = tuple(sorted(set(MESH_EXTENSIONS) | set(CLOUD_EXTENSIONS)))
GENERIC_NAMES: frozenset[str] = frozenset({  # file stems / folders that do not name the object (dataset layouts)
    "nontextured", "textured", "textured_simple", "model", "model_normalized", "models", "mesh", "meshes",
    "google_16k", "google_64k", "google_512k", "poisson", "tsdf", "scan", "scans", "object", "objects",
    "untitled", "scene", "collision", "visual", "points", "cloud", "pointcloud", "point_cloud", "merged",
    "output", "decimated", "simplified", "raw", "processed",
})
_MM_EXTENT = 2.0  # metres; a larger object is taken to be in millimetres
_MIN_CLOUD_POINTS = 10  # fewest points a loaded cloud may have (after deduplication)
_MAX_COORDINATE = 1000.0  # metres (after scale); farther from the origin is wrong units or a broken file
UNIT_CHECKS = ("warn", "error")  # what load_object does with an object that looks like millimetres
_INWARD_FLIP = 0.5  # share of confident convex-hull normals pointing inward above which a cloud's normals are flipped
_INWARD_MIXED = 0.1  # ... above which (up to _INWARD_FLIP) they are inconsistent: an error
_DENSE_FACTOR = 50  # dense samples per training sample before farthest-point subsampling


# --------------------------------------------------------------------------------------------------
# Building blocks for the built-ins
# --------------------------------------------------------------------------------------------------


def _loft(rings: np.ndarray, start: np.ndarray, end: np.ndarray) -> trimesh.Trimesh:
    """Close a stack of rings into a watertight tube with a pole vertex at each end.

    Args:
      rings: ``(K, n, 3)`` ring vertices; ring ``i`` is joined to ring ``i + 1`` (same vertex order).
      start, end: ``(3,)`` pole vertices joined by triangle fans to the first and last ring.

    Returns:
      The mesh, winding made outward (positive volume).
    """
    n_rings, n = rings.shape[:2]
    vertices = np.concatenate([start[None], rings.reshape(-1, 3), end[None]])
    idx = 1 + np.arange(n_rings * n).reshape(n_rings, n)
    nxt = np.roll(idx, -1, axis=1)
    a, b = idx[:-1].ravel(), nxt[:-1].ravel()
    c, d = nxt[1:].ravel(), idx[1:].ravel()
    sides = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    first = np.stack([np.zeros(n, int), nxt[0], idx[0]], 1)
    last = np.stack([np.full(n, len(vertices) - 1), idx[-1], nxt[-1]], 1)
    mesh = trimesh.Trimesh(vertices, np.concatenate([first, sides, last]), process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _superellipse(n: int, a, b, p) -> np.ndarray:
    """``(n, 2)`` points on ``|x/a|^p + |y/b|^p = 1``, counter-clockwise from +x."""
    phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    return np.stack([a * np.sign(c) * np.abs(c) ** (2 / p), b * np.sign(s) * np.abs(s) ** (2 / p)], 1)


def _ring(centre, e1, e2, a, b, p=2.0, n=64) -> np.ndarray:
    """``(n, 3)`` superellipse ring with semi-axes ``a`` along ``e1`` and ``b`` along ``e2``."""
    xy = _superellipse(n, a, b, p)
    return np.asarray(centre) + xy[:, :1] * np.asarray(e1) + xy[:, 1:] * np.asarray(e2)


def _finish(mesh: trimesh.Trimesh, target_extents=None) -> trimesh.Trimesh:
    """Optionally scale per axis to ``target_extents`` (metres), centre the bounding box, fix winding."""
    mesh = mesh.copy()
    if target_extents is not None:
        mesh.apply_scale(np.asarray(target_extents, float) / mesh.extents)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.fix_normals()
    _check_built(mesh)
    return mesh


def _check_built(mesh: trimesh.Trimesh) -> None:
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise MeshError("internal: a built-in object mesh is not watertight/outward; this is a bug")


def _with_normals(mesh: trimesh.Trimesh, vertex_normals: np.ndarray) -> tuple[trimesh.Trimesh, np.ndarray]:
    vn = np.asarray(vertex_normals, float)
    vn = vn / np.linalg.norm(vn, axis=1, keepdims=True)
    mesh.vertex_normals = vn  # kept in trimesh's cache for export/visualisation
    return mesh, vn


def _rounded_core_normals(points: np.ndarray, project) -> np.ndarray:
    """Normals of an offset surface ``core + ball(r)``: direction from the nearest core point."""
    d = points - project(points)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _build_sphere() -> tuple[trimesh.Trimesh, np.ndarray]:
    """Sphere of radius 0.04 m at the origin (test object); exact radial vertex normals."""
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    mesh.fix_normals()
    _check_built(mesh)
    return _with_normals(mesh, mesh.vertices)


def _build_box() -> tuple[trimesh.Trimesh, np.ndarray]:
    """Box 0.06 x 0.05 x 0.08 m (test object), edges and corners rounded with radius 4 mm.

    Built as a grid on the outer box surface whose vertices are mapped onto the rounded surface
    ``inner box + ball(r)``; vertex normals are exact.
    """
    half, r = np.array([0.03, 0.025, 0.04]), 0.004
    inner = half - r
    axis_vals = [
        np.concatenate(
            [
                np.linspace(-h, -hi, 5)[:-1],
                np.linspace(-hi, hi, max(3, int(round(2 * hi / 0.01)) + 1)),
                np.linspace(hi, h, 5)[1:],
            ]
        )
        for h, hi in zip(half, inner)
    ]
    vertices, faces = [], []
    for ax in range(3):
        b_ax, c_ax = (ax + 1) % 3, (ax + 2) % 3
        for sign in (1.0, -1.0):
            ub, uc = np.meshgrid(axis_vals[b_ax], axis_vals[c_ax], indexing="ij")
            q = np.zeros(ub.shape + (3,))
            q[..., ax], q[..., b_ax], q[..., c_ax] = sign * half[ax], ub, uc
            nb, nc = ub.shape
            base = sum(len(v) for v in vertices)
            ids = base + np.arange(nb * nc).reshape(nb, nc)
            i00, i10, i11, i01 = ids[:-1, :-1], ids[1:, :-1], ids[1:, 1:], ids[:-1, 1:]
            tri = np.concatenate(
                [np.stack([i00, i10, i11], -1).reshape(-1, 3), np.stack([i00, i11, i01], -1).reshape(-1, 3)]
            )
            faces.append(tri if sign > 0 else tri[:, ::-1])
            vertices.append(q.reshape(-1, 3))
    mesh = trimesh.Trimesh(np.concatenate(vertices), np.concatenate(faces), process=True)

    def project(p):
        return np.clip(p, -inner, inner)

    normals = _rounded_core_normals(mesh.vertices, project)
    mesh = trimesh.Trimesh(project(mesh.vertices) + r * normals, mesh.faces, process=False)
    mesh = _finish(mesh)
    return _with_normals(mesh, _rounded_core_normals(mesh.vertices, project))


def _build_teacan() -> tuple[trimesh.Trimesh, np.ndarray]:
    """Tea tin stand-in (the paper's 'teacan'): a closed cylinder 0.07 m in diameter, 0.10 m high.

    Both rims are rounded with radius 3 mm (the surface is ``core cylinder + ball(3 mm)``, so vertex
    normals are exact); axis along z, centred at the origin; 64 segments around.
    """
    radius, height, fillet, n = 0.035, 0.10, 0.003, 64
    core_r, z0, z1 = radius - fillet, -height / 2 + fillet, height / 2 - fillet
    prof = [(s * core_r, -height / 2) for s in (0.33, 0.66)]  # bottom disk (r, z)
    prof += [(core_r + fillet * np.cos(t), z0 + fillet * np.sin(t)) for t in np.linspace(-np.pi / 2, 0, 7)]
    prof += [(radius, z) for z in np.linspace(z0, z1, 11)[1:-1]]
    prof += [(core_r + fillet * np.cos(t), z1 + fillet * np.sin(t)) for t in np.linspace(0, np.pi / 2, 7)]
    prof += [(s * core_r, height / 2) for s in (0.66, 0.33)]  # top disk
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rings = np.array([np.stack([r * np.cos(phi), r * np.sin(phi), np.full(n, z)], 1) for r, z in prof])
    mesh = _loft(rings, np.array([0, 0, -height / 2]), np.array([0, 0, height / 2]))

    def project(p):
        rho = np.linalg.norm(p[:, :2], axis=1, keepdims=True)
        scale = np.minimum(1.0, core_r / np.maximum(rho, 1e-300))
        return np.concatenate([p[:, :2] * scale, np.clip(p[:, 2:], z0, z1)], axis=1)

    mesh = _finish(mesh)
    return _with_normals(mesh, _rounded_core_normals(mesh.vertices, project))


def _build_mustard_bottle() -> tuple[trimesh.Trimesh, np.ndarray]:
    """YCB 006 mustard bottle stand-in, 0.097 x 0.067 x 0.191 m overall (x, y, z), upright along z.

    A flattened rounded body (superellipse cross-section, exponent 2.5, half-axes 48.5 x 33.5 mm,
    bottom edge rounded with 8 mm), an S-shaped shoulder narrowing to a round neck (radius 12.5 mm)
    set 8 mm off-centre toward +x, and a cap that bends by 25 degrees toward +x and ends in a
    rounded nozzle. Lofted from horizontal/perpendicular rings, then scaled per axis (by a few
    percent) to the stated extents; vertex normals are the mesh's angle-weighted ones.
    """
    A, B, p_body, f = 0.0485, 0.0335, 2.5, 0.008
    neck_r, neck_x, n = 0.0125, 0.008, 64
    ex, ey, ez = np.eye(3)
    rings = []
    for s in (0.3, 0.6, 0.85):  # flat bottom
        rings.append(_ring([0, 0, 0], ex, ey, s * (A - f), s * (B - f), p_body, n))
    for t in np.linspace(0, np.pi / 2, 6):  # rounded bottom edge
        grow = f * np.sin(t)
        rings.append(_ring([0, 0, f - f * np.cos(t)], ex, ey, A - f + grow, B - f + grow, p_body, n))
    body_top, shoulder_h = 0.125, 0.035
    for z in np.linspace(f, body_top, 7)[1:]:
        rings.append(_ring([0, 0, z], ex, ey, A, B, p_body, n))
    for s in np.linspace(0, 1, 13)[1:]:  # S-shaped shoulder: vertical tangent at both ends
        w = 0.5 * (1 + np.cos(np.pi * s))
        rings.append(
            _ring(
                [neck_x * (1 - w), 0, body_top + shoulder_h * s],
                ex,
                ey,
                neck_r + (A - neck_r) * w,
                neck_r + (B - neck_r) * w,
                2.0 + (p_body - 2.0) * w,
                n,
            )
        )
    z_neck = body_top + shoulder_h + 0.004
    rings.append(_ring([neck_x, 0, z_neck], ex, ey, neck_r, neck_r, 2.0, n))
    bend_r, tilt = 0.03, np.radians(25.0)
    for beta in np.linspace(0, tilt, 6)[1:]:  # cap bends toward +x
        centre = [neck_x + bend_r * (1 - np.cos(beta)), 0, z_neck + bend_r * np.sin(beta)]
        rings.append(_ring(centre, [np.cos(beta), 0, -np.sin(beta)], ey, neck_r, neck_r, 2.0, n))
    axis = np.array([np.sin(tilt), 0, np.cos(tilt)])
    e1 = np.array([np.cos(tilt), 0, -np.sin(tilt)])
    base = np.array([neck_x + bend_r * (1 - np.cos(tilt)), 0, z_neck + bend_r * np.sin(tilt)])
    tip_r, cap_len, taper_len = 0.0045, 0.006, 0.008
    rings.append(_ring(base + cap_len * axis, e1, ey, neck_r, neck_r, 2.0, n))
    for s in np.linspace(0, 1, 6)[1:]:  # nozzle taper
        w = 0.5 * (1 + np.cos(np.pi * s))
        rad = tip_r + (neck_r - tip_r) * w
        rings.append(_ring(base + (cap_len + taper_len * s) * axis, e1, ey, rad, rad, 2.0, n))
    tip_base = base + (cap_len + taper_len) * axis
    for g in np.linspace(0, np.pi / 2, 6)[1:-1]:  # rounded nozzle tip
        rad = tip_r * np.cos(g)
        rings.append(_ring(tip_base + tip_r * np.sin(g) * axis, e1, ey, rad, rad, 2.0, n))
    mesh = _loft(np.array(rings), np.zeros(3), tip_base + tip_r * axis)
    mesh = _finish(mesh, target_extents=(0.097, 0.067, 0.191))
    return _with_normals(mesh, mesh.vertex_normals)


def _build_banana() -> tuple[trimesh.Trimesh, np.ndarray]:
    """YCB 011 banana stand-in, 0.178 x 0.109 x 0.037 m overall (x, y, z), lying in the x-y plane.

    A tube swept along a circular arc (radius 78 mm over 184 degrees, bulging toward +y: the stated
    extents need an almost semicircular banana) whose elliptical cross-section (half-axes 21 mm in
    the arc's plane, 18.5 mm across it, in the middle) tapers as ``(1 - |2u - 1|^3)^0.5`` toward
    both ends (``u`` in [0, 1] along the arc), which close smoothly; then scaled per axis (x by 0.998,
    y by 1.07) to the stated extents. Vertex normals are the mesh's angle-weighted ones.
    """
    arc_r, half_angle, b0, r0, n = 0.078, np.radians(92.0), 0.021, 0.0185, 48
    u = 0.5 * (1 - np.cos(np.pi * np.linspace(0, 1, 61)))  # clustered toward the closed ends
    psi = -half_angle + 2 * half_angle * u
    ez = np.array([0.0, 0.0, 1.0])
    rings = []
    for ui, ps in zip(u[1:-1], psi[1:-1]):
        g = (1 - abs(2 * ui - 1) ** 3) ** 0.5
        radial = np.array([np.sin(ps), np.cos(ps), 0.0])
        rings.append(_ring(arc_r * radial, radial, ez, b0 * g, r0 * g, 2.0, n))
    start = arc_r * np.array([np.sin(psi[0]), np.cos(psi[0]), 0.0])
    end = arc_r * np.array([np.sin(psi[-1]), np.cos(psi[-1]), 0.0])
    mesh = _loft(np.array(rings), start, end)
    mesh = _finish(mesh, target_extents=(0.178, 0.109, 0.037))
    return _with_normals(mesh, mesh.vertex_normals)


_BUILDERS = {
    "teacan": _build_teacan,
    "mustard_bottle": _build_mustard_bottle,
    "banana": _build_banana,
    "sphere": _build_sphere,
    "box": _build_box,
}
assert tuple(_BUILDERS) == BUILTIN_OBJECTS


@functools.lru_cache(maxsize=None)
def _builtin_cached(name: str) -> tuple[trimesh.Trimesh, np.ndarray]:
    return _BUILDERS[name]()


def _builtin(name: str) -> tuple[trimesh.Trimesh, np.ndarray]:
    if name not in _BUILDERS:
        raise MeshError(f"unknown built-in object '{name}'; built-ins: {', '.join(BUILTIN_OBJECTS)}")
    mesh, vn = _builtin_cached(name)
    mesh = mesh.copy()
    mesh.vertex_normals = vn
    return mesh, vn.copy()


def make_object(name: str) -> trimesh.Trimesh:
    """A built-in object as a watertight trimesh mesh in metres, centred on its bounding box.

    Names (see each builder's docstring for what it approximates): ``teacan`` (tea tin, cylinder
    0.07 m x 0.10 m), ``mustard_bottle`` (YCB 006, 0.097 x 0.067 x 0.191 m), ``banana`` (YCB 011,
    0.178 x 0.109 x 0.037 m), ``sphere`` (radius 0.04 m), ``box`` (0.06 x 0.05 x 0.08 m, rounded
    edges). A fresh copy is returned each call; its ``vertex_normals`` are the exact outward ones.

    Raises:
      MeshError: unknown name (the message lists the valid ones).
    """
    return _builtin(name)[0]


# --------------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ObjectSource:
    """An object to model: a mesh or a raw point cloud with outward normals.

    Attributes:
      name: short name: the given name, the built-in's, or :func:`object_name` of the file.
      mesh: watertight-if-possible mesh in metres with outward winding, or None for a cloud.
      points: ``(m, 3)`` cloud points in metres (validated, deduplicated), or None for a mesh.
      normals: ``(m, 3)`` outward unit normals of ``points`` (read or estimated), or None.
      source: the file path, or ``"builtin"``.
      vertex_normals: ``(V, 3)`` exact outward vertex normals of ``mesh`` when known (built-ins), else
        None (then crease-aware normals are computed from the faces).
      normals_estimated: True when a cloud's normals were estimated (:func:`estimate_normals`).
      loader_path: how the outward side was found: ``"builtin"``; for meshes ``"closed"``, ``"open"``
        or ``"visibility"`` (:data:`gpis_jax.orientation.MESH_PATHS`); for clouds ``"cloud"``
        (normals read from the file) or ``"cloud-estimated"``.
      loader_report: JSON-friendly facts of the loading (``cleaning`` and ``orientation`` dicts for
        meshes), or None for built-ins.
    """

    name: str
    mesh: trimesh.Trimesh | None = None
    points: np.ndarray | None = None
    normals: np.ndarray | None = None
    source: str = "builtin"
    vertex_normals: np.ndarray | None = None
    normals_estimated: bool = False
    loader_path: str = "builtin"
    loader_report: dict | None = None

    @property
    def is_cloud(self) -> bool:
        return self.mesh is None

    @property
    def extents(self) -> np.ndarray:
        """``(3,)`` axis-aligned bounding-box size, metres."""
        pts = self.points if self.mesh is None else self.mesh.vertices
        return np.ptp(pts, axis=0)


def _check_scale(scale) -> float:
    if scale is None:
        return 1.0
    try:
        s = float(scale)
    except (TypeError, ValueError):
        raise ConfigError(f"scale must be a positive number; got {scale!r}") from None
    if not (np.isfinite(s) and s > 0):
        raise ConfigError(f"scale must be a positive finite number; got {scale!r}")
    return s


def _warn_units(extents: np.ndarray, scale, where: str, unit_check: str = "warn", error=MeshError) -> None:
    if scale is None and float(np.max(extents)) > _MM_EXTENT:
        if unit_check == "error":
            raise error(
                f"{where}: largest extent is {float(np.max(extents)):.4g} m as given; extents look like millimetres "
                f"(objects are read in metres; more than {_MM_EXTENT:g} m is taken for a unit mistake); pass "
                "--scale 0.001 (scale=0.001), or --scale 1 if the object really is that large"
            )
        warnings.warn(
            f"{where}: largest extent is {float(np.max(extents)):.4g}; extents look like millimetres; "
            "pass --scale 0.001 (scale=0.001) if so",
            stacklevel=3,
        )


def _check_coordinates(points: np.ndarray, where: str, error) -> None:
    """Refuse coordinates (metres, after ``scale``) farther than :data:`_MAX_COORDINATE` from the origin."""
    reach = float(np.max(np.abs(points))) if len(points) else 0.0
    if not reach <= _MAX_COORDINATE:
        raise error(
            f"{where}: coordinates reach {reach:.4g} m from the origin (after scale); objects must lie within "
            f"{_MAX_COORDINATE:g} m of it (wrong units? pass --scale, e.g. 0.001 for millimetres)"
        )


def _orient_given_normals(points: np.ndarray, normals: np.ndarray, where: str) -> np.ndarray:
    """A cloud's own normals, checked against its convex hull (whose outward side is certain): flipped
    with a warning when most point inward, an error when inward and outward ones are mixed."""
    from gpis_jax.orientation import hull_inward_share

    inward, counted = hull_inward_share(points, normals)
    if counted == 0 or inward <= _INWARD_MIXED:
        return normals
    if inward > _INWARD_FLIP:
        warnings.warn(
            f"{where}: the file's normals point inward at {100 * inward:.0f}% of its {counted} convex-hull points; "
            "all normals were flipped to point outward (the GPIS needs outward normals)",
            stacklevel=4,
        )
        return -normals
    raise PointCloudError(
        f"{where}: the file's normals are inconsistent: {100 * inward:.0f}% of {counted} convex-hull points have "
        "inward normals, the rest outward; fix them so every normal points out of the object, or drop them "
        "(give points only) to have them estimated"
    )


def _check_name(name) -> str:
    if not isinstance(name, str) or not name.strip() or any(c in name for c in "/\\\0") or name.strip() in (".", ".."):
        raise ConfigError(f"object name must be a non-empty string without path separators; got {name!r}")
    return name.strip()


def object_name(spec, name: str | None = None) -> str:
    """The name an object goes by: ``name`` if given (checked), a built-in's own name, else the file
    stem, or when the stem is generic (:data:`GENERIC_NAMES`, any case) the nearest folder above it
    whose name is not (``ycb/025_mug/google_16k/nontextured.stl`` -> ``025_mug``; the stem if every
    folder is generic). A spec without a supported extension (a name already) is returned as it is.

    Raises:
      ConfigError: ``name`` empty or holding a path separator.
    """
    if name is not None:
        return _check_name(name)
    spec = str(spec)
    if spec in _BUILDERS:
        return spec
    path = Path(spec).expanduser()
    stem = path.stem if path.suffix.lower() in SUPPORTED_EXTENSIONS else path.name  # a name stays itself
    if stem.lower() not in GENERIC_NAMES:
        return stem
    for folder in path.absolute().parents:
        if folder.name and folder.name.lower() not in GENERIC_NAMES:
            return folder.name
    return stem


def _loaded_mesh(mesh: trimesh.Trimesh, components: str, where: str) -> tuple[trimesh.Trimesh, str, dict]:
    """Clean and orient a loaded mesh (metres); warn when something was removed or the winding
    needed more than the mesh's own closed, consistent faces. Returns ``(mesh, path, report)``."""
    cleaned, cleaning = clean_mesh(mesh, components=components, where=where)
    oriented, orientation = orient_mesh(cleaned, where=where)
    notes = [f"cleaned before sampling ({cleaning.describe()})"] if cleaning.changed else []
    if orientation.path != "closed" or orientation.flipped_faces or notes:
        notes.append(("the cleaned mesh is " if notes else "mesh is ") + orientation.describe())
    if notes:
        warnings.warn(f"{where}: " + "; ".join(notes) + f" [loader path: {orientation.path}]", stacklevel=3)
    report = {"cleaning": dataclasses.asdict(cleaning), "orientation": dataclasses.asdict(orientation)}
    return oriented, orientation.path, report


def _geometry_from_trimesh(loaded, where: str):
    """Split what trimesh loaded into ``(mesh or None, cloud points or None, cloud normals or None)``."""
    geoms = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    meshes = [g for g in geoms if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    if meshes:
        merged = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
        # drop UVs/colours and merge coincident vertices so texture seams do not open the surface
        mesh = trimesh.Trimesh(np.asarray(merged.vertices), np.asarray(merged.faces), process=True)
        if len(mesh.faces) == 0 or mesh.area <= 0:
            raise MeshError(f"{where}: mesh has no faces of positive area")
        return mesh, None, None
    clouds = [g for g in geoms if len(getattr(g, "vertices", ())) > 0]
    if not clouds:
        raise MeshError(f"{where}: file holds no geometry (no faces and no points; empty or unreadable)")
    points = np.concatenate([np.asarray(g.vertices, float) for g in clouds])
    normals = None
    if len(clouds) == 1:
        # trimesh keeps a PLY's raw vertex properties here; nx/ny/nz are the normals if present
        # (a dict of columns for ASCII files, a structured array for binary ones)
        raw = getattr(clouds[0], "metadata", {}).get("_ply_raw", {})
        data = raw.get("vertex", {}).get("data", {}) if isinstance(raw, dict) else {}
        names = (data.dtype.names or ()) if isinstance(data, np.ndarray) else tuple(data)
        if all(k in names for k in ("nx", "ny", "nz")):
            normals = np.stack([np.asarray(data[k], float).reshape(-1) for k in ("nx", "ny", "nz")], 1)
    return None, points, normals


def _load_array_cloud(path: Path, where: str):
    try:
        loaded = np.load(path, allow_pickle=False)
    except Exception as e:
        raise PointCloudError(f"{where}: could not read as {path.suffix} ({type(e).__name__}: {e})") from None
    if path.suffix.lower() == ".npz":
        with loaded:
            keys = list(loaded.keys())
            if "points" not in keys:
                raise PointCloudError(
                    f"{where}: NPZ needs key 'points' (and optionally 'normals'); keys found: {keys}"
                )
            points = np.asarray(loaded["points"])
            normals = np.asarray(loaded["normals"]) if "normals" in keys else None
        return points, normals
    arr = np.asarray(loaded)
    if arr.ndim != 2 or arr.shape[1] not in (3, 6):
        raise PointCloudError(
            f"{where}: NPY array must have shape (m, 3) points or (m, 6) points+normals; got {arr.shape}"
        )
    return arr[:, :3], (arr[:, 3:] if arr.shape[1] == 6 else None)


def load_object(spec: str, *, scale: float | None = None, name: str | None = None,
                components: str = "all", unit_check: str = "warn") -> ObjectSource:
    """Load an object: a built-in name, a mesh file or a raw point cloud with (or without) normals.

    Args:
      spec: one of :data:`BUILTIN_OBJECTS`, or a path to a mesh (``.obj .stl .ply .off .glb .gltf``;
        scenes are flattened with their transforms and concatenated) or a cloud: a PLY without faces
        (normals from vertex properties ``nx ny nz`` if present), ``.npy`` (``(m, 6)`` points+normals
        or ``(m, 3)`` points), ``.npz`` (key ``points``, optional key ``normals``). Clouds without
        normals get :func:`estimate_normals`.
      scale: multiplies all coordinates (e.g. 0.001 for a file in millimetres). When None and the
        largest extent exceeds 2 (it looks like millimetres), a warning says to pass 0.001.
      name: the object's name in results, tables and titles; default :func:`object_name` of ``spec``.
      components: mesh pieces to keep: ``"all"`` non-debris pieces or the ``"largest"``
        (:func:`gpis_jax.mesh_cleaning.clean_mesh`).
      unit_check: what an object that looks like millimetres (``scale`` None, largest extent > 2)
        gets: ``"warn"`` (a warning) or ``"error"`` (MeshError / PointCloudError; planning uses it).

    Returns:
      An :class:`ObjectSource` in metres (if ``scale`` was right), mesh cleaned and wound outward
      (``loader_path`` says how).

    Raises:
      MeshError: unknown built-in and no such file, unreadable/empty mesh file, unsupported extension,
        nothing of positive area left after cleaning, coordinates beyond 1000 m (after ``scale``).
      PointCloudError: unreadable/empty cloud, NaN/inf, zero normals, bad shapes, too few points,
        coordinates beyond 1000 m, given normals partly inward (mostly inward ones are flipped, warned).
      ConfigError: ``scale`` not a positive finite number; a bad ``name`` or ``components``.

    Warns:
      UserWarning: extents look like millimetres; a mesh that cleaning changed or whose outward side
        was not given by closed, consistent winding (the message names the loader path).
    """
    s = _check_scale(scale)
    spec = str(spec)
    label = object_name(spec, name)
    if components not in COMPONENT_MODES:
        raise ConfigError(f"components must be one of {COMPONENT_MODES}; got {components!r}")
    if unit_check not in UNIT_CHECKS:
        raise ConfigError(f"unit_check must be one of {UNIT_CHECKS}; got {unit_check!r}")
    if spec in _BUILDERS:
        mesh, vn = _builtin(spec)
        if s != 1.0:
            mesh.apply_scale(s)
            mesh.vertex_normals = vn
        return ObjectSource(name=label, mesh=mesh, source="builtin", vertex_normals=vn)
    path = Path(spec).expanduser()
    ext = path.suffix.lower()
    if not path.exists():
        hint = f" and not a built-in ({', '.join(BUILTIN_OBJECTS)})" if not ext else ""
        err = PointCloudError if ext in (".npy", ".npz") else MeshError
        raise err(f"object file '{spec}' does not exist{hint}")
    if not path.is_file():
        raise MeshError(f"'{spec}' is not a file")
    if ext not in SUPPORTED_EXTENSIONS:
        raise MeshError(
            f"'{spec}': unsupported file type '{ext or '(none)'}'; supported: "
            f"{', '.join(SUPPORTED_EXTENSIONS)} or a built-in name ({', '.join(BUILTIN_OBJECTS)})"
        )
    where = str(path)
    if path.stat().st_size == 0:
        err = PointCloudError if ext in (".npy", ".npz") else MeshError
        raise err(f"{where}: file is empty (0 bytes)")

    if ext in (".npy", ".npz"):
        points, normals = _load_array_cloud(path, where)
        mesh = None
    else:
        try:
            loaded = trimesh.load(str(path), process=True)
        except Exception as e:
            raise MeshError(f"{where}: could not read as {ext} ({type(e).__name__}: {e})") from None
        mesh, points, normals = _geometry_from_trimesh(loaded, where)

    if mesh is not None:
        _check_coordinates(np.asarray(mesh.vertices) * s, where, MeshError)
        _warn_units(mesh.extents, scale, where, unit_check, MeshError)
        if s != 1.0:
            mesh.apply_scale(s)
        mesh, loader_path, report = _loaded_mesh(mesh, components, where)
        return ObjectSource(name=label, mesh=mesh, source=where, loader_path=loader_path, loader_report=report)

    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PointCloudError(f"{where}: points must have shape (m, 3); got {pts.shape}")
    if len(pts) == 0:
        raise PointCloudError(f"{where}: cloud has no points")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        rows = ", ".join(str(i) for i in np.flatnonzero(bad)[:10])
        raise PointCloudError(f"{where}: points contain NaN/inf in rows [{rows}]")
    if len(pts) < _MIN_CLOUD_POINTS:
        raise PointCloudError(f"{where}: {len(pts)} points given; need at least {_MIN_CLOUD_POINTS}")
    _check_coordinates(pts * s, where, PointCloudError)
    _warn_units(np.ptp(pts, axis=0), scale, where, unit_check, PointCloudError)
    pts = pts * s
    estimated = normals is None
    if estimated:
        normals = estimate_normals(pts)
    samples, _ = validate_samples(pts, normals, min_points=_MIN_CLOUD_POINTS, where=where)
    if not estimated:
        samples = samples._replace(normals=_orient_given_normals(samples.points, samples.normals, where))
    return ObjectSource(
        name=label,
        points=samples.points,
        normals=samples.normals,
        source=where,
        normals_estimated=estimated,
        loader_path="cloud-estimated" if estimated else "cloud",
        loader_report={"points": int(len(samples.points)), "normals_estimated": bool(estimated)},
    )


# --------------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------------


def _face_frames(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Face areas ``(F,)`` (m^2) and unit face normals ``(F, 3)`` (zero for degenerate faces)."""
    tri = np.asarray(mesh.triangles, float)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(cross, axis=1)
    normals = np.where(length[:, None] > 0, cross / np.where(length > 0, length, 1.0)[:, None], 0.0)
    return 0.5 * length, normals


def _crease_corner_normals(mesh: trimesh.Trimesh, face_normals: np.ndarray, crease: float) -> np.ndarray:
    """Per-corner normals ``(F, 3, 3)``: angle-weighted mean of the normals of the faces around the
    corner's vertex that lie within ``crease`` (radians) of this face's normal."""
    faces = np.asarray(mesh.faces)
    n_faces = len(faces)
    angles = np.nan_to_num(np.asarray(mesh.face_angles, float))
    corner_vertex = faces.reshape(-1)
    corner_face = np.repeat(np.arange(n_faces), 3)
    order = np.argsort(corner_vertex, kind="stable")
    sorted_vertex = corner_vertex[order]
    group_start = np.searchsorted(sorted_vertex, corner_vertex, side="left")
    group_size = np.searchsorted(sorted_vertex, corner_vertex, side="right") - group_start
    total = int(group_size.sum())
    if total > 50_000_000:  # pathological fans: fall back to flat face normals
        return np.repeat(face_normals[:, None, :], 3, axis=1)
    owner = np.repeat(np.arange(len(corner_vertex)), group_size)  # corner receiving the sum
    offset = np.arange(total) - np.repeat(np.cumsum(group_size) - group_size, group_size)
    other = order[np.repeat(group_start, group_size) + offset]  # corner contributing
    f_own, f_other = corner_face[owner], corner_face[other]
    similar = np.einsum("ei,ei->e", face_normals[f_own], face_normals[f_other]) >= np.cos(crease)
    weight = angles.reshape(-1)[other] * similar
    acc = np.zeros((len(corner_vertex), 3))
    np.add.at(acc, owner, weight[:, None] * face_normals[f_other])
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    flat = np.repeat(face_normals, 3, axis=0)
    acc = np.where(length > 1e-12, acc / np.where(length > 1e-12, length, 1.0), flat)
    return acc.reshape(n_faces, 3, 3)


def _mesh_random_samples(source: ObjectSource, count: int, rng: np.random.Generator):
    """``count`` area-weighted random surface points ``(count, 3)`` and Phong normals ``(count, 3)``."""
    mesh = source.mesh
    area, face_n = _face_frames(mesh)
    if source.vertex_normals is not None:
        corner_n = np.asarray(source.vertex_normals, float)[np.asarray(mesh.faces)]
    else:
        corner_n = _crease_corner_normals(mesh, face_n, CREASE_ANGLE)
    cdf = np.cumsum(area)
    face = np.minimum(np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right"), len(area) - 1)
    r1, r2 = rng.random(count), rng.random(count)
    s1 = np.sqrt(r1)
    bary = np.stack([1 - s1, s1 * (1 - r2), s1 * r2], axis=1)
    tri = np.asarray(mesh.triangles, float)[face]
    points = np.einsum("nk,nki->ni", bary, tri)
    normals = np.einsum("nk,nki->ni", bary, corner_n[face])
    length = np.linalg.norm(normals, axis=1)
    fallback = (length < 1e-9) | (np.einsum("ni,ni->n", normals, face_n[face]) <= 0.1 * length)
    normals = np.where(fallback[:, None], face_n[face], normals / np.where(length > 0, length, 1.0)[:, None])
    return points, normals


def _check_count(count, name: str) -> int:
    if int(count) != count or count < 1:
        raise ConfigError(f"{name}: count must be an integer >= 1; got {count}")
    return int(count)


def candidate_pool(source: ObjectSource, count: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The points that :func:`sample_surface` and greedy residual sampling
    (:mod:`gpis_jax.residual_samples`) choose ``count`` training samples from: ``(P, 3)`` metres and
    ``(P, 3)`` outward unit normals. Meshes: ``50 * count`` (at least 2,000) area-weighted random
    points with smooth normals (seeded by ``seed``). Clouds: the given points."""
    if source.mesh is None:
        return source.points, source.normals
    return _mesh_random_samples(source, pool_size(_check_count(count, "candidate_pool")), np.random.default_rng(seed))


def pool_size(count: int) -> int:
    """Points of a mesh's candidate pool for ``count`` training samples: ``50 * count``, at least 2,000."""
    return max(_DENSE_FACTOR * count, 2000)


def sample_surface(source: ObjectSource, count: int = 60, seed: int = 0, *, normal_weight: float = 0.0) -> SurfaceSamples:
    """Training samples for the GPIS (paper Eq. 7-8): about ``count`` evenly spread surface points.

    Meshes: ``50 * count`` (at least 2,000) area-weighted random points with smooth outward normals,
    then ``count`` of them by farthest-point subsampling. Clouds: farthest-point subsample of the
    given points (all of them if there are fewer). The same ``seed`` always gives the same output.

    Args:
      source: from :func:`load_object`.
      count: points wanted (the paper uses 60).
      seed: random seed of the dense sampling and of the first farthest point.
      normal_weight: ``[gpis] sample_normal_weight``: > 0 measures the farthest-point distance
        between oriented points (:func:`farthest_point_subsample`), so thin walls get samples on
        both sides; 0 (default) is the plain distance.

    Returns:
      :class:`SurfaceSamples` in the object's frame, metres, validated by :func:`validate_samples`.
    """
    count = _check_count(count, "sample_surface")
    where = f"surface samples of '{source.name}'"
    points, normals = candidate_pool(source, count, seed)
    idx = farthest_point_subsample(points, count, seed=seed, normals=normals, normal_weight=normal_weight)
    samples, _ = validate_samples(points[idx], normals[idx], min_points=min(10, count), where=where)
    return samples


def dense_samples(source: ObjectSource, count: int = 2000, seed: int = 12345) -> SurfaceSamples:
    """Held-out evaluation samples: ``count`` plain area-weighted random surface points + normals.

    Unlike :func:`sample_surface` there is no farthest-point step, and the default seed differs, so
    the points are not the training ones. For clouds: a random subset of the given points (all of
    them, shuffled, if there are fewer than ``count``). Only exact duplicates are dropped.

    Returns:
      :class:`SurfaceSamples`, metres, in the object's frame.
    """
    count = _check_count(count, "dense_samples")
    where = f"dense samples of '{source.name}'"
    rng = np.random.default_rng(seed)
    if source.mesh is not None:
        points, normals = _mesh_random_samples(source, count, rng)
    else:
        idx = rng.permutation(len(source.points))[:count]
        points, normals = source.points[idx], source.normals[idx]
    samples, _ = validate_samples(points, normals, min_points=min(10, count), duplicate_tol=0.0, where=where)
    return samples
