"""Which way is out: outward normals for meshes and raw point clouds, safe for concave objects.

The GPIS is fitted to surface points with OUTWARD normals (paper Eq. 8): pointing away from the
material, so on a bowl's or mug's inner surface they point into the cavity. Votes "away from the
centroid" get exactly those surfaces wrong, so nothing here uses them.

Meshes (:func:`orient_mesh`), after :func:`gpis_jax.mesh_cleaning.clean_mesh`, take one of three paths
(:data:`MESH_PATHS`; the loader's warning names it):

- ``"closed"``: every edge is shared by exactly two faces, traversed in opposite directions
  (consistent winding). The mesh's own face normals are used; each connected piece is flipped only
  if its signed volume has the wrong sign: positive for a piece nested in an even number of others
  (a solid), negative inside an odd number (the wall of a cavity; nesting by the unsigned generalised
  winding number ``|w|`` of the other pieces, libigl ``winding_number``).
- ``"open"``: consistent winding but with open (boundary) edges. The same rule, the signed volume
  taken with every boundary loop capped by a fan to its centroid, so it does not depend on where
  the origin is (an open mesh's plain signed volume does).
- ``"visibility"``: inconsistent winding or non-manifold edges, or a piece that encloses no volume
  even when capped (an open sheet). The faces are split into orientable patches and wound
  consistently within each (libigl ``bfs_orient``); then each patch is turned so that its front
  side is the one visible from outside: ambient occlusion (libigl ``ambient_occlusion``: the share of
  rays from a point over the hemisphere about a direction that hit the mesh, in either direction of
  winding) is measured just in front of and just behind sampled faces, and the less occluded side
  is the outside (the inside of a bowl sees the sky through its opening; the back of its wall sees
  the other wall). Ties (a patch occluded alike on both sides: the wall of a sealed cavity) keep
  the sign of the patch's capped volume. The rays are cast in coordinates scaled to a unit
  bounding-box diagonal (libigl's ray-triangle test has an absolute tolerance that misses the
  triangles of centimetre-sized meshes in metres).

Raw clouds (:func:`orient_cloud_normals`, used by :func:`gpis_jax.samples.estimate_normals` after the
PCA normals): a minimum spanning tree propagation (Hoppe et al. 1992, as Open3D's
``orient_normals_consistent_tangent_plane`` and PCL do) whose seeds are convex-hull vertices, whose
outward direction the hull itself gives; see its docstring for the edge relations and limits.

Units are the input's (metres); every frame is the object's. Host-side NumPy/SciPy/libigl.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import ConvexHull, QhullError, cKDTree

from .errors import MeshError, PointCloudError
from .mesh_cleaning import edge_counts, vertex_components

try:
    import igl
except ImportError as e:  # pragma: no cover - the dependency is declared in pyproject.toml
    raise ImportError(f"gpis_jax.orientation needs libigl (pip install 'libigl>=2.6'); importing it failed: {e}") from e

__all__ = ["MESH_PATHS", "MeshOrientation", "orient_mesh", "orient_cloud_normals", "hull_inward_share"]

MESH_PATHS = ("closed", "open", "visibility")
_SHEET_VOLUME = 1e-4  # x area^(3/2): a capped piece enclosing less is an open sheet (visibility path)
_NESTING_LIMIT = 64  # more pieces than this: nesting is not measured (every piece taken as a solid)
_RAYS = 48  # ambient-occlusion rays per sampled face and side
_FACES_PER_PATCH = 200  # faces sampled per patch for the visibility vote
_VOTE_TIE = 0.02  # |vote| below this (share of rays) is a tie
_STEP = 1e-5  # offset of the ray origins off the face, x bounding-box diagonal


@dataclasses.dataclass(frozen=True)
class MeshOrientation:
    """How :func:`orient_mesh` decided the outward side (JSON-friendly).

    path: one of :data:`MESH_PATHS`; pieces: connected pieces; open_edges, non_manifold_edges: edge
    counts of the input; flipped_faces: faces whose winding was reversed; patches: orientable patches
    oriented by visibility (0 unless path is ``"visibility"``).
    """

    path: str
    pieces: int
    open_edges: int
    non_manifold_edges: int
    flipped_faces: int
    patches: int = 0

    def describe(self) -> str:
        """One sentence for the loader's warning naming the path taken."""
        if self.path == "closed":
            return "closed with consistent winding, so its own face normals are used" + (
                f" ({self.flipped_faces} faces flipped: signed volume was negative)" if self.flipped_faces else "")
        if self.path == "open":
            return (f"not watertight ({self.open_edges} open edges); its winding is consistent, so its own face "
                    "normals are used, made outward by the signed volume with the holes capped")
        return (f"winding inconsistent or open sheet ({self.open_edges} open edges, {self.non_manifold_edges} "
                f"non-manifold edges): {self.patches} orientable patches were each turned to face the side "
                "visible from outside (ray casting); check the normals (e.g. gpis-grasp gpis)")


def _scaled(vertices: np.ndarray) -> np.ndarray:
    """Vertices moved and scaled so that the bounding box is centred with a unit diagonal."""
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    return (vertices - 0.5 * (low + high)) / max(float(np.linalg.norm(high - low)), 1e-300)


def _capped_volume(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, float]:
    """``(signed volume with every boundary loop fan-capped to its centroid, area)`` of ``faces``."""
    tri = vertices[faces]
    origin = tri.reshape(-1, 3).mean(axis=0)
    rel = tri - origin
    volume = np.einsum("fi,fi->", rel[:, 0], np.cross(rel[:, 1], rel[:, 2])) / 6.0
    area = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    _, counts, inverse = edge_counts(faces)
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    boundary = directed[counts[inverse] == 1]
    if len(boundary):
        ids, local = np.unique(boundary, return_inverse=True)
        local = local.reshape(-1, 2)
        graph = coo_matrix((np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(len(ids), len(ids)))
        n_loops, loop = connected_components(graph, directed=False)
        centroid = np.zeros((n_loops, 3))
        np.add.at(centroid, loop, vertices[ids])
        centroid /= np.bincount(loop, minlength=n_loops)[:, None]
        g = centroid[loop[local[:, 0]]] - origin
        u, v = vertices[boundary[:, 0]] - origin, vertices[boundary[:, 1]] - origin
        volume += np.einsum("fi,fi->", g, np.cross(v, u)) / 6.0  # cap triangle (g, v, u) closes edge u -> v
    return float(volume), area


def _nesting_depth(vertices: np.ndarray, faces: np.ndarray, label: np.ndarray, pieces: int) -> np.ndarray:
    """Per piece: how many other pieces enclose it (unsigned winding number ``|w| > 1/2`` at one of its faces)."""
    depth = np.zeros(pieces, dtype=int)
    if pieces < 2 or pieces > _NESTING_LIMIT:
        return depth
    scaled = _scaled(vertices)
    probes = np.stack([scaled[faces[np.flatnonzero(label == p)[0]]].mean(axis=0) for p in range(pieces)])
    for other in range(pieces):
        w = np.abs(igl.winding_number(scaled, faces[label == other].astype(np.int64), probes))
        inside = w > 0.5
        inside[other] = False
        depth += inside
    return depth


def _visibility_orient(vertices: np.ndarray, faces: np.ndarray, subset: np.ndarray, seed: int = 0):
    """Re-wind the faces ``subset`` (bool mask) patch by patch to face the side seen from outside.

    Returns ``(new faces (F, 3), number of patches)``; faces outside ``subset`` are unchanged and
    take part as occluders only.
    """
    scaled = _scaled(vertices)
    all_faces = faces.astype(np.int64)
    chosen = np.flatnonzero(subset)
    wound, patch = igl.bfs_orient(all_faces[chosen])
    wound = np.asarray(wound)
    patch = np.unique(np.asarray(patch), return_inverse=True)[1].reshape(-1)
    n_patches = int(patch.max()) + 1
    tri = scaled[wound]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    normal = cross / np.maximum(area, 1e-300)[:, None]
    centre = tri.mean(axis=1)
    rng = np.random.default_rng(seed)
    picks = []
    for p in range(n_patches):
        members = np.flatnonzero((patch == p) & (area > 0))
        if len(members) > _FACES_PER_PATCH:
            members = rng.choice(members, _FACES_PER_PATCH, replace=False, p=area[members] / area[members].sum())
        picks.append(members)
    sample = np.concatenate(picks) if picks else np.zeros(0, int)
    occluders = scaled.copy()
    front = igl.ambient_occlusion(occluders, all_faces, centre[sample] + _STEP * normal[sample], normal[sample], _RAYS)
    back = igl.ambient_occlusion(occluders, all_faces, centre[sample] - _STEP * normal[sample], -normal[sample], _RAYS)
    vote = np.bincount(patch[sample], weights=area[sample] * (back - front), minlength=n_patches)
    weight = np.bincount(patch[sample], weights=area[sample], minlength=n_patches)
    vote = vote / np.maximum(weight, 1e-300)
    out = faces.copy()
    for p in range(n_patches):
        members = np.flatnonzero(patch == p)
        if abs(vote[p]) >= _VOTE_TIE:
            keep = vote[p] > 0
        else:  # occluded alike on both sides: the capped volume decides
            keep = _capped_volume(vertices, wound[members])[0] >= 0
        out[chosen[members]] = wound[members] if keep else wound[members][:, ::-1]
    return out, n_patches


def orient_mesh(mesh: trimesh.Trimesh, *, where: str = "mesh") -> tuple[trimesh.Trimesh, MeshOrientation]:
    """Outward winding for a cleaned mesh by the first path that applies (module docstring).

    Args:
      mesh: a triangle mesh, metres (cleaned: :func:`gpis_jax.mesh_cleaning.clean_mesh`); not modified.
      where: names the mesh in error messages.

    Returns:
      ``(mesh with outward winding (same vertices, faces in the same order), MeshOrientation)``.

    Raises:
      MeshError: a mesh without faces.
    """
    vertices = np.asarray(mesh.vertices, float)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0:
        raise MeshError(f"{where}: mesh has no faces")
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    _, counts, inverse = edge_counts(faces)
    n_open, n_non_manifold = int((counts == 1).sum()), int((counts > 2).sum())
    consistent = n_non_manifold == 0 and len(np.unique(directed, axis=0)) == len(directed)
    pieces, label = vertex_components(faces, len(vertices))
    out = faces.copy()
    sheets = np.zeros(len(faces), dtype=bool)
    patches = 0
    if consistent:
        depth = _nesting_depth(vertices, faces, label, pieces)
        for p in range(pieces):
            members = label == p
            volume, area = _capped_volume(vertices, faces[members])
            if abs(volume) <= _SHEET_VOLUME * area**1.5:
                sheets |= members
            elif (volume > 0) != (depth[p] % 2 == 0):
                out[members] = faces[members][:, ::-1]
    if not consistent or sheets.any():
        out, patches = _visibility_orient(vertices, out, ~np.zeros(len(faces), bool) if not consistent else sheets)
    path = "visibility" if patches else ("open" if n_open else "closed")
    flipped = int(np.count_nonzero(~(out == faces).all(axis=1)))
    report = MeshOrientation(path=path, pieces=int(pieces), open_edges=n_open, non_manifold_edges=n_non_manifold,
                             flipped_faces=flipped, patches=int(patches))
    return trimesh.Trimesh(vertices, out, process=False), report


# ---------------------------------------------------------------------------------- clouds

_TANGENTIAL = 0.5  # |n . d| below this for both ends: the neighbour lies in both tangent planes
_FACING = 0.7  # |n . d| above this for both ends: the neighbour lies across a wall or a gap
_SEED_CONFIDENCE = 0.5  # hull seeds need |n . h| above this (h: the hull's outward direction there)


def _hull_seeds(points: np.ndarray, normals: np.ndarray, members: np.ndarray):
    """Convex-hull vertices of one connected piece: ``(indices, confidence |n . h|, sign of n . h)``.

    ``h`` is the mean outward normal of the hull facets at the vertex. At a hull vertex of a smooth
    surface the outward normal lies inside the hull's normal cone, so ``sign(n . h)`` is its sign.
    """
    pts = points[members]
    try:
        hull = ConvexHull(pts, qhull_options="QJ")
    except (QhullError, ValueError):  # flat or tiny piece: its farthest point from its own centre
        far = int(np.argmax(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))
        radial = pts[far] - pts.mean(axis=0)
        dot = float(normals[members[far]] @ radial) / max(float(np.linalg.norm(radial)), 1e-300)
        return members[[far]], np.array([abs(dot)]), np.array([1.0 if dot >= 0 else -1.0])
    direction = np.zeros((len(pts), 3))
    for k in range(3):
        np.add.at(direction, hull.simplices[:, k], hull.equations[:, :3])
    vertices = np.unique(hull.simplices)
    h = direction[vertices] / np.maximum(np.linalg.norm(direction[vertices], axis=1, keepdims=True), 1e-300)
    dot = np.einsum("ij,ij->i", normals[members[vertices]], h)
    return members[vertices], np.abs(dot), np.where(dot >= 0, 1.0, -1.0)


def hull_inward_share(points, normals) -> tuple[float, int]:
    """How many given normals point INTO the object where that is certain: at the convex-hull vertices
    of the whole cloud (:func:`_hull_seeds`) whose normal is not nearly tangent to the hull there
    (``|n . h| > 0.5``). Returns ``(share pointing inward, vertices counted)``; ``(0.0, 0)`` when none
    qualifies. Outward normals give a share near 0, an inside-out set near 1."""
    pts = np.asarray(points, float)
    nrm = np.asarray(normals, float)
    if len(pts) < 4:
        return 0.0, 0
    _, confidence, sign = _hull_seeds(pts, nrm, np.arange(len(pts)))
    counted = confidence > _SEED_CONFIDENCE
    if not counted.any():
        return 0.0, 0
    return float(np.mean(sign[counted] < 0)), int(counted.sum())


def _pair_relation(normals: np.ndarray, offset_dir: np.ndarray, i: np.ndarray, j: np.ndarray):
    """For neighbour pairs ``(i, j)`` with unit offsets ``offset_dir``: ``(relation, cost)``.

    relation: +1 where the oriented normals keep the signs of ``normals[i]``, ``normals[j]`` relative
    to each other, -1 where one must flip (see :func:`orient_cloud_normals`); cost: its unreliability
    (pairs that are neither tangential nor facing are judged by the nearer rule at a cost above 2).
    """
    a_i = np.einsum("ei,ei->e", normals[i], offset_dir)
    a_j = np.einsum("ei,ei->e", normals[j], offset_dir)
    dot = np.einsum("ei,ei->e", normals[i], normals[j])
    tangential = (np.abs(a_i) < _TANGENTIAL) & (np.abs(a_j) < _TANGENTIAL)
    facing = (np.abs(a_i) > _FACING) & (np.abs(a_j) > _FACING)
    use_tangential = tangential | (~facing & (np.abs(a_i) + np.abs(a_j) < _TANGENTIAL + _FACING))
    relation = np.where(use_tangential, np.where(dot >= 0, 1, -1), np.where(a_i * a_j > 0, -1, 1))
    cost = np.where(use_tangential, 1.0 - np.abs(dot), 1.0 - np.abs(a_i * a_j)) + np.where(tangential | facing, 0.0, 2.0)
    return relation, cost


def orient_cloud_normals(points, normals, k: int = 12) -> np.ndarray:
    """Consistently outward signs for unoriented normals of a raw cloud (e.g. PCA normals).

    Graph: each point's ``k`` nearest neighbours (scipy ``cKDTree``). With ``d`` the unit offset of a
    pair and ``n_i, n_j`` its (unoriented) normals, an edge says whether the two signs agree:

    - *tangential* pair (``|n_i . d|, |n_j . d| < 0.5``: a neighbour along the surface): oriented
      normals agree, ``sign(n_i . n_j)``; cost ``1 - |n_i . n_j|``;
    - *facing* pair (``|n_i . d|, |n_j . d| > 0.7``: across a thin wall or a narrow gap): oriented
      normals point both away from each other (a wall) or both toward each other (a gap), i.e.
      ``sign(n_i . d) = -sign(n_j . d)`` after orientation; cost ``1 - |n_i . d| |n_j . d|``.
      The common rule (treating them as tangential) would make the two sides of a thin wall agree;
    - other pairs are judged by the nearer of the two rules at a cost above 2, so they are used
      only where nothing else connects.

    Seeds: per connected piece, the convex-hull vertices whose normal is within 60 degrees of the
    hull's outward direction there (:func:`_hull_seeds`), each joined to a virtual root by an edge
    of cost ``1 - |n . h|``: a hull vertex is always visible from outside, whatever the concavities.
    The minimum spanning tree (scipy) of the graph with the root is walked from the root (breadth
    first); each seed takes the hull's sign, every other point its parent's sign times the relation.
    So each smooth region is oriented from its most reliable seed, and regions without one (a
    bowl's or mug's inner surface) are reached over the rim or across the wall.

    Limits: the sampling must resolve walls and gaps (neighbours across a wall thinner than the point
    spacing may be taken as tangential) and sharp edges (a crease sampled by one or two points); open
    one-sided scans have no defined outside beyond what the hull sees.

    Args:
      points: ``(m, 3)`` finite positions, metres.
      normals: ``(m, 3)`` unit normals, any signs.
      k: neighbours per point (clipped to ``m - 1``).

    Returns:
      ``(m, 3)`` the normals with signs chosen (unit length).
    """
    points = np.asarray(points, float)
    normals = np.asarray(normals, float)
    m = len(points)
    if m < 4 or normals.shape != points.shape:
        raise PointCloudError(f"orient_cloud_normals: need (m, 3) points and normals with m >= 4; got "
                              f"{points.shape} and {normals.shape}")
    k = min(int(k), m - 1)
    dist, nbr = cKDTree(points).query(points, k=k + 1)
    i_idx = np.repeat(np.arange(m), k)
    j_idx = nbr[:, 1:].reshape(-1)
    offset = points[j_idx] - points[i_idx]
    length = np.linalg.norm(offset, axis=1)
    ok = length > 0
    i_idx, j_idx, offset, length = i_idx[ok], j_idx[ok], offset[ok], length[ok]
    _, cost = _pair_relation(normals, offset / length[:, None], i_idx, j_idx)
    spacing = max(float(dist[:, 1:].mean()), 1e-300)
    cost = np.maximum(cost + 1e-3 * length / spacing, 1e-9)  # prefer near neighbours; > 0 for sparsity
    graph = coo_matrix((cost, (i_idx, j_idx)), shape=(m, m)).tocsr()
    graph = graph.maximum(graph.T)
    n_pieces, piece = connected_components(graph, directed=False)
    seeds, confidence, seed_sign = [], [], []
    for p in range(n_pieces):
        index, conf, sign = _hull_seeds(points, normals, np.flatnonzero(piece == p))
        good = conf > _SEED_CONFIDENCE
        if not good.any():
            good = conf == conf.max()
        seeds.append(index[good])
        confidence.append(conf[good])
        seed_sign.append(sign[good])
    seeds, confidence, seed_sign = np.concatenate(seeds), np.concatenate(confidence), np.concatenate(seed_sign)
    root = m
    rows = np.concatenate([graph.tocoo().row, np.full(len(seeds), root)])
    cols = np.concatenate([graph.tocoo().col, seeds])
    vals = np.concatenate([graph.tocoo().data, np.maximum(1.0 - confidence, 1e-9)])
    full = coo_matrix((vals, (rows, cols)), shape=(m + 1, m + 1)).tocsr()
    full = full.maximum(full.T)
    tree = minimum_spanning_tree(full)
    tree = tree + tree.T
    order, parent = breadth_first_order(tree, root, directed=False, return_predecessors=True)
    children = order[1:]
    parents = parent[children]
    inner = parents != root
    offset = points[children[inner]] - points[parents[inner]]
    relation = np.ones(len(children), dtype=int)
    relation[inner], _ = _pair_relation(normals, offset / np.linalg.norm(offset, axis=1, keepdims=True),
                                        parents[inner], children[inner])
    seed_sign_of = np.zeros(m + 1)
    seed_sign_of[seeds] = seed_sign
    sign = np.ones(m + 1)
    for child, par, rel in zip(children.tolist(), parents.tolist(), relation.tolist()):
        # parents come before children in breadth-first order
        sign[child] = seed_sign_of[child] if par == root else sign[par] * rel
    oriented = normals * sign[:m, None]
    return oriented / np.linalg.norm(oriented, axis=1, keepdims=True)
