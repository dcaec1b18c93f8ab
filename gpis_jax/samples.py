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
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import ConvexHull, cKDTree
from scipy.spatial.distance import cdist

from gpis_jax.errors import ConfigError, PointCloudError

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
    """Outward unit normals of a raw cloud by PCA over the ``k`` nearest neighbours.

    Each normal is the eigenvector of the smallest eigenvalue of the covariance of the point and its
    ``k`` nearest neighbours (scipy ``cKDTree``). Orientation (Hoppe et al. 1992 style):

    1. a k-NN graph keeps only *tangential* neighbour pairs (the offset makes an angle of more than
       60 degrees with both normals), so pairs facing each other across a thin wall are not linked;
    2. a minimum spanning tree of that graph with edge cost ``1 - |n_i . n_j|`` is grown from, per
       connected piece, the point farthest from the centroid, whose normal is set to point away from
       the centroid (at the farthest point the outward normal always does);
    3. every other normal is flipped to agree with its parent in the tree;
    4. finally, if the mean of ``n . (p - centroid)`` is negative, all normals are flipped.

    Limits: works for closed, reasonably dense clouds of convex, star-shaped and smoothly non-convex
    objects (tubes, bottles, a curved banana). It can fail where the sampling is coarser than a wall's
    thickness or a gap's width, across sharp edges sampled with only one or two points, on pieces
    disconnected from the rest (their orientation falls back to the centroid rule), and on open scans
    (one-sided views), where "outward" is undefined; check such clouds visually or supply normals.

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
    tree = cKDTree(pts)
    dist, nbr = tree.query(pts, k=k + 1)  # column 0 is the point itself
    local = pts[nbr] - pts[nbr].mean(axis=1, keepdims=True)  # (m, k+1, 3)
    cov = np.einsum("mki,mkj->mij", local, local)
    _, vecs = np.linalg.eigh(cov)
    normals = vecs[:, :, 0]  # smallest eigenvalue

    centroid = pts.mean(axis=0)
    radial = pts - centroid
    # start from the centroid rule; the tree propagation below overrides it where it disagrees
    normals = np.where((np.einsum("mi,mi->m", normals, radial) < 0)[:, None], -normals, normals)

    # tangential k-NN edges, cost 1 - |n_i . n_j| (+ a tiny distance term to break ties)
    i_idx = np.repeat(np.arange(m), k)
    j_idx = nbr[:, 1:].reshape(-1)
    offset = pts[j_idx] - pts[i_idx]
    off_len = np.linalg.norm(offset, axis=1)
    ok = off_len > 0
    off_dir = np.where(ok[:, None], offset / np.where(ok, off_len, 1.0)[:, None], 0.0)
    tangential = (np.abs(np.einsum("ei,ei->e", normals[i_idx], off_dir)) < 0.5) & (
        np.abs(np.einsum("ei,ei->e", normals[j_idx], off_dir)) < 0.5
    )
    keep = ok & tangential
    i_idx, j_idx, off_len = i_idx[keep], j_idx[keep], off_len[keep]
    scale = max(float(dist[:, 1:].mean()), 1e-300)
    cost = 1.0 - np.abs(np.einsum("ei,ei->e", normals[i_idx], normals[j_idx])) + 1e-3 * off_len / scale
    cost = np.maximum(cost, 1e-9)  # zero weights would vanish from the sparse graph
    graph = coo_matrix((cost, (i_idx, j_idx)), shape=(m, m)).tocsr()
    graph = graph.maximum(graph.T)
    tree_graph = minimum_spanning_tree(graph)
    tree_graph = tree_graph + tree_graph.T
    n_comp, labels = connected_components(tree_graph, directed=False)
    far = np.linalg.norm(radial, axis=1)
    for c in range(n_comp):
        members = np.flatnonzero(labels == c)
        root = members[np.argmax(far[members])]
        if np.dot(normals[root], radial[root]) < 0:
            normals[root] = -normals[root]
        order, parent = breadth_first_order(tree_graph, root, directed=False, return_predecessors=True)
        for node in order[1:]:  # parents come before children in BFS order
            if np.dot(normals[node], normals[parent[node]]) < 0:
                normals[node] = -normals[node]
    if np.mean(np.einsum("mi,mi->m", normals, radial)) < 0:
        normals = -normals
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def farthest_point_subsample(points, count: int, seed: int = 0) -> np.ndarray:
    """Indices of ``count`` points chosen by greedy farthest-point sampling (deterministic).

    The first index is drawn with ``numpy.random.default_rng(seed)``; each next one is the point
    farthest (Euclidean) from all chosen so far (ties: the lowest index). The same inputs always give
    the same indices, in selection order. If ``count >= m`` all ``m`` indices are returned, still in
    farthest-point order.

    Args:
      points: ``(m, 3)`` positions, metres.
      count: how many to choose, ``>= 1``.
      seed: picks the starting point.

    Returns:
      ``(min(count, m),)`` int64 indices into ``points``.
    """
    pts = as_xyz_array(points, "points", "farthest_point_subsample")
    m = len(pts)
    if int(count) != count or count < 1:
        raise ConfigError(f"farthest_point_subsample: count must be an integer >= 1; got {count}")
    if m == 0:
        raise PointCloudError("farthest_point_subsample: no points given")
    count = min(int(count), m)
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = int(np.random.default_rng(seed).integers(m))
    d2 = np.sum((pts - pts[chosen[0]]) ** 2, axis=1)
    d2[chosen[0]] = -np.inf  # never pick a chosen index again (matters with duplicates)
    for t in range(1, count):
        nxt = int(np.argmax(d2))
        chosen[t] = nxt
        d2 = np.minimum(d2, np.sum((pts - pts[nxt]) ** 2, axis=1))
        d2[nxt] = -np.inf
    return chosen
