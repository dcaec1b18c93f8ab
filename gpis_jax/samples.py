"""Surface samples (points + outward normals) for the GPIS training set (paper Sec. III-B2, Eq. 7-8).

The GPIS is fitted to ``m`` surface points ``p_i`` (Eq. 7) and their outward unit normals ``n_i``
(Eq. 8); the paper uses ``m = 60``. This module holds the container for such a set, its host-side
validation (shapes, finite values, normals, duplicates), PCA normal estimation for raw clouds, and
deterministic farthest-point subsampling. Everything here is NumPy on the host: it runs once, before
any tracing. Units are metres; frames are whatever frame the points are given in (the object frame).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import ConvexHull, cKDTree
from scipy.spatial.distance import cdist

from gpis_jax.errors import ConfigError, PointCloudError
from gpis_jax.orientation import orient_cloud_normals

__all__ = [
    "SurfaceSamples",
    "validate_samples",
    "estimate_normals",
    "farthest_point_subsample",
    "cloud_diameter",
]

_ZERO_NORMAL = 1e-12  # normals shorter than this (before normalising) are rejected
_MAX_LISTED = 10  # how many offending rows an error message lists


class SurfaceSamples(NamedTuple):
    """Surface points with outward unit normals (paper Eq. 7-8).

    Attributes:
      points: ``(m, 3)`` float64, metres, object/world frame.
      normals: ``(m, 3)`` float64 unit vectors pointing OUT of the object.
    """

    points: np.ndarray
    normals: np.ndarray


def format_rows(mask: np.ndarray) -> str:
    """Format the indices where ``mask`` is true, listing at most ``_MAX_LISTED``."""
    idx = np.flatnonzero(mask)
    shown = ", ".join(str(i) for i in idx[:_MAX_LISTED])
    more = f", ... ({idx.size} rows in all)" if idx.size > _MAX_LISTED else ""
    return f"[{shown}{more}]"


def as_xyz_array(x, name: str, where: str) -> np.ndarray:
    """``x`` as a float64 ``(m, 3)`` array, or :class:`PointCloudError` naming ``name`` and ``where``."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise PointCloudError(f"{where}: {name} is not a numeric array ({e})") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise PointCloudError(f"{where}: {name} must have shape (m, 3); got {arr.shape}")
    return arr


def cloud_diameter(points: np.ndarray) -> float:
    """Largest pairwise distance of ``points`` ``(m, 3)`` (metres); the ``p_max`` of paper Eq. 9.

    Exact: computed over the convex-hull vertices (joggled hull, so flat or collinear clouds work),
    or over all pairs for small clouds.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    cand = pts
    if len(pts) > 500:
        try:
            cand = pts[ConvexHull(pts, qhull_options="QJ").vertices]
        except Exception:  # degenerate beyond joggling (e.g. all points equal): use all points
            cand = pts
    best = 0.0
    for start in range(0, len(cand), 1024):  # chunks bound the memory for large hulls
        best = max(best, float(cdist(cand[start : start + 1024], cand).max()))
    return best


def _keep_first_unique(points: np.ndarray, tol: float) -> np.ndarray:
    """Boolean mask keeping the first of every group of points closer than ``tol`` (greedy, in order)."""
    m = len(points)
    keep = np.ones(m, dtype=bool)
    if m < 2:
        return keep
    pairs = cKDTree(points).query_pairs(r=tol, output_type="ndarray")  # rows (i, j) with i < j
    if len(pairs) == 0:
        return keep
    pairs = pairs[np.lexsort((pairs[:, 0], pairs[:, 1]))]  # sort by j, then i
    js, starts = np.unique(pairs[:, 1], return_index=True)
    ends = np.append(starts[1:], len(pairs))
    for j, s, e in zip(js, starts, ends):
        # j is dropped when it is within tol of an earlier point that was kept
        if keep[pairs[s:e, 0]].any():
            keep[j] = False
    return keep


def validate_samples(
    points,
    normals,
    *,
    min_points: int = 10,
    duplicate_tol: float = 1e-4,
    where: str = "surface samples",
) -> tuple[SurfaceSamples, dict]:
    """Check a point/normal set on the host and return it cleaned.

    Checks, in order: shapes ``(m, 3)`` each with the same ``m``; finite values (the error lists the
    bad rows); zero-length normals (listed; other normals are normalised to unit length); at least
    ``min_points`` points; then removes points closer than ``duplicate_tol * diameter`` to an earlier
    kept point (the first of a group is kept; ``diameter`` is the largest pairwise distance, the
    ``p_max`` of Eq. 9) and checks ``min_points`` again.

    Args:
      points: ``(m, 3)`` positions, metres.
      normals: ``(m, 3)`` outward normals (any positive length).
      min_points: fewest points accepted (after deduplication).
      duplicate_tol: duplicate threshold as a fraction of the cloud diameter (0 drops only exact
        duplicates).
      where: names the data in error messages (e.g. a file path).

    Returns:
      ``(SurfaceSamples, info)`` with float64 arrays; ``info`` has ``n_input``, ``n_duplicates``,
      ``duplicate_tol_m`` (metres), ``n_normalised`` (normals whose length was not 1 to 1e-6),
      ``diameter_m`` and ``kept_indices`` (indices into the input rows).

    Raises:
      PointCloudError: on any failed check; the message says what, where and what is valid.
    """
    pts = as_xyz_array(points, "points", where)
    nrm = as_xyz_array(normals, "normals", where)
    if pts.shape[0] != nrm.shape[0]:
        raise PointCloudError(
            f"{where}: points and normals must have the same number of rows; "
            f"got points {pts.shape} and normals {nrm.shape}"
        )
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise PointCloudError(f"{where}: points contain NaN/inf in rows {format_rows(bad)}")
    bad = ~np.isfinite(nrm).all(axis=1)
    if bad.any():
        raise PointCloudError(f"{where}: normals contain NaN/inf in rows {format_rows(bad)}")
    length = np.linalg.norm(nrm, axis=1)
    bad = length < _ZERO_NORMAL
    if bad.any():
        raise PointCloudError(
            f"{where}: normals have zero length in rows {format_rows(bad)}; every point needs an outward normal"
        )
    n_normalised = int(np.count_nonzero(np.abs(length - 1.0) > 1e-6))
    nrm = nrm / length[:, None]
    m = pts.shape[0]
    if m < min_points:
        raise PointCloudError(f"{where}: {m} points given; need at least {min_points}")
    if not (np.isfinite(duplicate_tol) and duplicate_tol >= 0.0):
        raise ConfigError(f"{where}: duplicate_tol must be finite and >= 0; got {duplicate_tol}")
    diameter = cloud_diameter(pts)
    tol = float(duplicate_tol) * diameter
    if diameter == 0.0:
        keep = np.zeros(m, dtype=bool)
        keep[0] = True
    else:
        keep = _keep_first_unique(pts, tol)
    n_dup = int(m - np.count_nonzero(keep))
    if np.count_nonzero(keep) < min_points:
        raise PointCloudError(
            f"{where}: only {np.count_nonzero(keep)} distinct points remain after dropping {n_dup} "
            f"duplicates (closer than {tol:.3g} m = {duplicate_tol:g} x diameter {diameter:.3g} m); "
            f"need at least {min_points}"
        )
    info = {
        "n_input": m,
        "n_duplicates": n_dup,
        "duplicate_tol_m": tol,
        "n_normalised": n_normalised,
        "diameter_m": diameter,
        "kept_indices": np.flatnonzero(keep),
    }
    return SurfaceSamples(points=pts[keep].copy(), normals=nrm[keep].copy()), info


def estimate_normals(points, k: int = 12) -> np.ndarray:
    """Outward unit normals of a raw cloud: PCA over the ``k`` nearest neighbours, then orientation.

    Each normal is the eigenvector of the smallest eigenvalue of the covariance of the point and its
    ``k`` nearest neighbours (scipy ``cKDTree``). Its sign is chosen by
    :func:`gpis_jax.orientation.orient_cloud_normals`: a minimum spanning tree propagation seeded at
    convex-hull vertices (always visible from outside), with a wall-aware rule for neighbours across
    a thin wall; no centroid vote, so the inner surfaces of bowls and mugs come out pointing into the
    cavity (away from the material). A second pass refits each plane to the neighbours whose oriented
    normals are within 60 degrees of the point's (dropping those across a thin wall, which tilt the
    first fit), keeps the sign their normals agree on, and orients once more.

    Limits (see ``orient_cloud_normals``): the sampling must resolve walls, gaps and sharp edges;
    open one-sided scans have no defined outside beyond what the convex hull sees; check such clouds
    visually or supply normals.

    Args:
      points: ``(m, 3)`` positions, metres, ``m >= 4``.
      k: neighbours per point (clipped to ``m - 1``), ``k >= 3``.

    Returns:
      ``(m, 3)`` float64 unit normals.

    Raises:
      PointCloudError: bad shape, NaN/inf, too few points.
      ConfigError: ``k < 3``.
    """
    pts = as_xyz_array(points, "points", "estimate_normals")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise PointCloudError(f"estimate_normals: points contain NaN/inf in rows {format_rows(bad)}")
    m = len(pts)
    if m < 4:
        raise PointCloudError(f"estimate_normals: {m} points given; need at least 4")
    if k < 3:
        raise ConfigError(f"estimate_normals: k must be >= 3; got {k}")
    k = min(int(k), m - 1)
    _, nbr = cKDTree(pts).query(pts, k=k + 1)  # column 0 is the point itself
    oriented = orient_cloud_normals(pts, _plane_normals(pts, nbr), k=k)
    # second pass: fit each plane to the neighbours facing the same way only, so that points across a
    # thin wall (whose oriented normals oppose) do not tilt it; then orient again
    same_side = np.einsum("mki,mi->mk", oriented[nbr], oriented) > 0.5
    refined = _plane_normals(pts, nbr, same_side)
    reference = np.einsum("mk,mki->mi", same_side, oriented[nbr])
    refined = np.where((np.einsum("mi,mi->m", refined, reference) < 0)[:, None], -refined, refined)
    refined = np.where((same_side.sum(axis=1) >= 4)[:, None], refined, oriented)
    return orient_cloud_normals(pts, refined, k=k)


def _plane_normals(points: np.ndarray, neighbours: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Unit normals ``(m, 3)`` (any sign) of the least-squares planes through each row of
    ``points[neighbours]`` ``(m, k+1)``: the covariance's smallest eigenvector (``mask``: rows used)."""
    local = points[neighbours]
    weight = np.ones(neighbours.shape) if mask is None else mask.astype(float)
    mean = np.einsum("mk,mki->mi", weight, local) / np.maximum(weight.sum(axis=1), 1.0)[:, None]
    centred = (local - mean[:, None, :]) * weight[..., None]
    _, vectors = np.linalg.eigh(np.einsum("mki,mkj->mij", centred, centred))
    return vectors[:, :, 0]


def farthest_point_subsample(points, count: int, seed: int = 0, *, normals=None, normal_weight: float = 0.0,
                             start=None) -> np.ndarray:
    """Indices of ``count`` points chosen by greedy farthest-point sampling (deterministic).

    The first index is drawn with ``numpy.random.default_rng(seed)``; each next one is the point
    farthest from all chosen so far (ties: the lowest index). The distance is Euclidean, or with
    ``normals`` and ``normal_weight = w > 0`` that of oriented points,
    ``d^2 = |p_i - p_j|^2 + (w p_max)^2 |n_i - n_j|^2`` (``p_max``: :func:`cloud_diameter`): the two
    sides of a thin wall, a few millimetres apart but with opposite normals, are then far apart, so
    both get samples (and sharply curved parts a few more). The same inputs always give the same
    indices, in selection order. If ``count >= m`` all ``m`` indices are returned, still in
    farthest-point order.

    Args:
      points: ``(m, 3)`` positions, metres.
      count: how many to choose, ``>= 1``.
      seed: picks the starting point.
      normals: ``(m, 3)`` unit normals (used only when ``normal_weight > 0``).
      normal_weight: ``w`` above (dimensionless, >= 0).
      start: indices already chosen (distinct, fewer than ``count``): the result begins with them and
        continues farthest from them (``seed`` is then not used); None: one seeded start point.

    Returns:
      ``(min(count, m),)`` int64 indices into ``points``.
    """
    pts = as_xyz_array(points, "points", "farthest_point_subsample")
    m = len(pts)
    if int(count) != count or count < 1:
        raise ConfigError(f"farthest_point_subsample: count must be an integer >= 1; got {count}")
    if not (np.isfinite(normal_weight) and normal_weight >= 0):
        raise ConfigError(f"farthest_point_subsample: normal_weight must be finite and >= 0; got {normal_weight}")
    if m == 0:
        raise PointCloudError("farthest_point_subsample: no points given")
    if normal_weight > 0:
        nrm = as_xyz_array(normals, "normals", "farthest_point_subsample")
        if nrm.shape != pts.shape:
            raise PointCloudError(f"farthest_point_subsample: normals {nrm.shape} must match points {pts.shape}")
        pts = np.hstack([pts, (normal_weight * cloud_diameter(pts)) * nrm])
    count = min(int(count), m)
    first = [int(np.random.default_rng(seed).integers(m))] if start is None else [int(i) for i in start]
    chosen = np.empty(count, dtype=np.int64)
    chosen[: len(first)] = first
    d2 = np.full(m, np.inf)
    for i in first:
        d2 = np.minimum(d2, np.sum((pts - pts[i]) ** 2, axis=1))
    d2[first] = -np.inf  # never pick a chosen index again (matters with duplicates)
    for t in range(len(first), count):
        nxt = int(np.argmax(d2))
        chosen[t] = nxt
        d2 = np.minimum(d2, np.sum((pts - pts[nxt]) ** 2, axis=1))
        d2[nxt] = -np.inf
    return chosen
