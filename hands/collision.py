"""Self-collision of the hand links: a sphere model for the planner and an exact MuJoCo check.

The hand MJCFs keep links from colliding with each other (contype 2 / conaffinity 1), so nothing
in physics stops fingers from passing through each other. This module gives the planner a
differentiable stand-in for link-link contact and gives result evaluation an exact check:

* :func:`build_self_collision` (host side, NumPy) covers every colliding link geom (bodies other
  than the world, contype or conaffinity non-zero: the geoms of :func:`hands.kinematics.load_hand`'s
  link points) with spheres fixed in the BODY frames, and lists the sphere pairs to check.
* :func:`sphere_centres_world` (pure JAX, one configuration) puts the sphere centres in the world;
  :func:`pair_distances` gives the signed clearance of every checked pair (gradient-safe).
* :func:`self_penetration_mujoco` (host side, MuJoCo C) measures the deepest penetration between
  the REAL geoms (boxes, capsules, ...) of the same body pairs, for a batch of configurations.

Sphere covers (geom frame; every sphere of one geom has the same radius):
  capsule (radius r, half-length h): spheres of radius r centred on the segment, at most r / 2
      apart. The union equals the capsule except for shallow waists between neighbouring spheres:
      every capsule point lies within ``CAPSULE_TOLERANCE r = r (1 - sqrt(1 - 1/16)) < 0.032 r``
      of the union.
  cylinder: as a capsule of the same radius and segment (the union contains the cylinder up to the
      same waist tolerance and bulges up to r beyond its flat ends).
  sphere: itself. ellipsoid: as the box of its radii.
  box (half-extents a_i): a grid of n_1 x n_2 x n_3 equal spheres at the cell centres (cell
      half-sizes s_i = a_i / n_i) of radius ``R = sqrt(s_1^2 + s_2^2 + s_3^2)``: the union CONTAINS
      the box (no under-coverage) and reaches ``R - sum_i s_i |u_i|`` beyond it along a unit
      direction u (box frame): ``e_i = R - s_i`` beyond the faces normal to axis i, never more
      than ``R - min_i s_i`` (see :func:`box_bulges`). The grid, of at most MAX_SPHERES_PER_BOX
      spheres, minimises the face-area-weighted mean of the e_i plus SPHERE_COST_M per sphere
      (for a long link a row along its longest axis, for a flat box a 2-D grid across its two
      longest axes). Then the covers are refined at rest: where the real geoms of two checked
      bodies are CLEARANCE_FLOOR_M (2 mm) or more apart at q* or at q = 0 but their spheres keep
      less than min(REST_MARGIN_M = 1 mm, 20 % of that gap), the boxes of both bodies take grids
      that reach at most CLEARANCE_SHARE (40 %) of the gap toward the other geom (tightened in
      later rounds while still needed). On the built-in hands the link-box bulges e_i are about
      2-15 mm, the palms' more; :func:`describe_self_collision` reports them per geom.
  mesh: as the box bounding its vertices (in the geom frame).

Pairs checked: spheres of DIFFERENT bodies, minus every pair of bodies that touch by design:
  (a) parent-child: MuJoCo's filterparent rule on weld groups (``body_weldid``: bodies welded
      together count as one): two bodies are excluded when they share a weld group or when one's
      weld group is the weld group of the other's parent. Unlike MuJoCo, the rule also applies to
      the palm, which the MJCF welds to the world only because it has no free joint, so the palm
      and the finger bases mounted on it are excluded;
  (b) the body pairs of the MJCF's ``<contact><exclude>`` (``model.exclude_signature``);
  (c) body pairs of which some spheres overlap both at the natural posture q* and at q = 0
      (clipped into the joint limits): they touch by design, so no planner could separate them.
      The rest refinement above leaves such overlaps only where the real geoms are less than
      CLEARANCE_FLOOR_M apart, or where a cover cannot get finer (on the built-in hands: the
      DoraHand palm box and its rotating fingers' middle links, 4 mm apart).
Rules (a) and (b) are those of MuJoCo; :func:`describe_self_collision` lists the pairs each rule
excluded, by body names, and the real rest gaps of the (c) pairs. :func:`self_penetration_mujoco`
excludes the same body pairs by default.

Frames and units: sphere offsets are in their body frames; world positions follow the palm pose
``x_world = palm_pos + palm_rot @ x_palm`` as in :mod:`hands.kinematics`. Metres, radians.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from gpis_jax.errors import HandSpecError, OptionError
from gpis_jax.safe_math import safe_norm

from .kinematics import Hand, body_fingers, forward

CAPSULE_SPACING = 0.5  # neighbouring capsule spheres at most this many radii apart
CAPSULE_TOLERANCE = 1 - np.sqrt(1 - (CAPSULE_SPACING / 2) ** 2)  # waist depth / r (< 0.032)
MAX_SPHERES_PER_BOX = 24
MAX_CELLS_PER_AXIS = 8
SPHERE_COST_M = 0.002  # a box gets another sphere only if that cuts its mean bulge by more (m)
CLEARANCE_FLOOR_M = 0.002  # real rest gaps below this: links that touch by design, not refined
CLEARANCE_RANGE_M = 0.05  # real rest gaps beyond this are not measured
CLEARANCE_SHARE = 0.4  # a refined box reaches at most this share of a rest gap toward the other geom
REST_MARGIN_M = 0.001  # sphere clearance wanted at rest where the real geoms leave room
REFINE_ROUNDS = 6
REFINE_TIGHTEN = 0.7  # each further round of a pair still too close scales its gaps by this
EXCESS_COST = 4.0  # cost of reaching 1 m over a rest-clearance limit, in metres of mean bulge

RULES = ("parent_child", "mjcf_exclude", "touching_at_rest")


@dataclasses.dataclass(frozen=True, eq=False)
class SelfCollisionSpheres:
    """Spheres covering the hand's colliding link geoms, in body frames, and the pairs to check (pytree).

    Data fields (host NumPy float64 arrays, read-only; cast to the dtype of ``q`` where used):
      offset: (S, 3) sphere centres in their body frames (m).
      radius: (S,) sphere radii (m).

    Meta fields (static, hashable):
      body: (S,) MuJoCo body id of each sphere.
      finger: (S,) finger index of each sphere's body (-1: the palm and bodies welded to it).
      geom: (S,) MuJoCo geom id each sphere covers.
      pairs: (K,) pairs ``(i, j)`` of sphere indices (i < j) to check; :attr:`pair_index` as an
          int array (K, 2).
      excluded_body_pairs: sorted body-id pairs ``(a, b)`` (a < b) NOT checked, by any rule of the
          module docstring; :func:`self_penetration_mujoco` ignores contacts between them too.
    """

    offset: np.ndarray
    radius: np.ndarray
    body: tuple[int, ...]
    finger: tuple[int, ...]
    geom: tuple[int, ...]
    pairs: tuple[tuple[int, int], ...]
    excluded_body_pairs: tuple[tuple[int, int], ...]

    @property
    def num_spheres(self) -> int:
        return len(self.body)

    @property
    def num_pairs(self) -> int:
        return len(self.pairs)

    @property
    def pair_index(self) -> np.ndarray:
        """(K, 2) int: sphere indices of each checked pair."""
        return np.asarray(self.pairs, dtype=np.int64).reshape(-1, 2)


jax.tree_util.register_dataclass(
    SelfCollisionSpheres,
    data_fields=["offset", "radius"],
    meta_fields=["body", "finger", "geom", "pairs", "excluded_body_pairs"],
)


# ------------------------------------------------------------------------- sphere covers (host)

def _segment_spheres(radius: float, half_length: float):
    """Capsule/cylinder cover: centres on the z segment [-h, h], at most CAPSULE_SPACING r apart."""
    count = 1 if half_length <= 0 else int(np.ceil(2 * half_length / (CAPSULE_SPACING * radius))) + 1
    z = np.linspace(-half_length, half_length, count) if count > 1 else np.zeros(1)
    centres = np.stack([np.zeros(count), np.zeros(count), z], 1)
    return centres, np.full(count, radius)


def box_bulges(half, cells) -> tuple[float, np.ndarray]:
    """Radius ``R`` and per-axis face bulges ``e_i = R - s_i`` (3,) of a box grid cover (m).

    ``half``: (3,) box half-extents; ``cells``: (3,) grid cells per axis, or (G, 3) for G grids at once
    (then ``R`` (G,) and the bulges (G, 3)); ``s_i = half_i / cells_i``.
    Along a unit direction ``u`` (box frame) the union reaches ``R - sum_i s_i |u_i|`` further
    than the box (the difference of their support functions; ``e_i`` for ``u`` = axis i).
    """
    cell_half = np.asarray(half, float) / np.asarray(cells, float)
    radius = np.linalg.norm(cell_half, axis=-1)
    return (float(radius) if radius.ndim == 0 else radius), np.expand_dims(radius, -1) - cell_half


def _box_cells(half, constraints=()) -> tuple[int, int, int]:
    """The grid of one box (cells per axis).

    Among the grids of at most MAX_SPHERES_PER_BOX spheres, minimises the face-area-weighted
    mean bulge + SPHERE_COST_M per sphere + EXCESS_COST times the summed excess over the
    rest-clearance ``constraints``: pairs ``(|u| (3,), d)`` (box frame, m) asking the union to
    reach at most ``CLEARANCE_SHARE * d`` further than the box along the direction u of a
    neighbour that is d away at rest (see :func:`box_bulges`).
    """
    half = np.maximum(np.asarray(half, float), 1e-9)
    directions = np.array([u for u, _ in constraints]).reshape(-1, 3)
    limits = CLEARANCE_SHARE * np.array([d for _, d in constraints], float)
    area = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]])
    weight = area / area.sum()
    grids = np.array(list(itertools.product(range(1, MAX_CELLS_PER_AXIS + 1), repeat=3)))  # (G, 3), product order
    counts = np.prod(grids, axis=1)
    grids, counts = grids[counts <= MAX_SPHERES_PER_BOX], counts[counts <= MAX_SPHERES_PER_BOX]
    radius, bulge = box_bulges(half, grids)  # (G,), (G, 3): every grid at once
    reach = radius[:, None] - (half / grids) @ directions.T  # (G, C)
    excess = np.sum(np.maximum(reach - limits, 0.0), axis=1)
    keys = bulge @ weight + SPHERE_COST_M * counts + EXCESS_COST * excess
    best, best_key = 0, np.inf
    for k, key in enumerate(keys.tolist()):  # the first grid that no later one beats by 1e-12
        if key < best_key - 1e-12:
            best, best_key = k, key
    return tuple(int(c) for c in grids[best])


def _box_spheres(half, centre=None, constraints=()):
    """Box cover (see the module docstring): centres (N, 3) in the geom frame, radii (N,).

    ``half``: (3,) half-extents, ``centre``: (3,) box centre in the geom frame (default 0).
    """
    half = np.asarray(half, float)
    centre = np.zeros(3) if centre is None else np.asarray(centre, float)
    cells = _box_cells(half, constraints)
    radius, _ = box_bulges(half, cells)
    axes = [(-h + (2 * np.arange(n) + 1) * h / n) for h, n in zip(half, cells)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return grid + centre, np.full(len(grid), radius)


def _geom_box(model: mujoco.MjModel, geom: int):
    """(half-extents (3,), centre (3,)) in the geom frame of the box a box-like geom is covered as,
    or None for spheres, capsules and cylinders."""
    kind, size = int(model.geom_type[geom]), np.asarray(model.geom_size[geom], float)
    if kind in (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        return size, np.zeros(3)
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = int(model.geom_dataid[geom])
        start, count = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        vertices = np.asarray(model.mesh_vert[start:start + count], float)
        low, high = vertices.min(0), vertices.max(0)
        return (high - low) / 2, (high + low) / 2
    return None


def _geom_spheres(model: mujoco.MjModel, geom: int, constraints=()):
    """Sphere cover of one geom in its GEOM frame: centres (N, 3) m, radii (N,) m.

    ``constraints``: rest clearances of a box-like geom (see :func:`_box_cells`).
    """
    kind, size = int(model.geom_type[geom]), np.asarray(model.geom_size[geom], float)
    types = mujoco.mjtGeom
    if kind == types.mjGEOM_SPHERE:
        return np.zeros((1, 3)), np.array([size[0]])
    if kind in (types.mjGEOM_CAPSULE, types.mjGEOM_CYLINDER):
        return _segment_spheres(size[0], size[1])
    if kind in (types.mjGEOM_BOX, types.mjGEOM_ELLIPSOID, types.mjGEOM_MESH):
        half, centre = _geom_box(model, geom)
        return _box_spheres(half, centre, constraints)
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom) or f"#{geom}"
    raise HandSpecError(
        f"geom {name!r} of type {types(kind).name} cannot be covered by spheres; hand links must be "
        f"box, capsule, cylinder, sphere, ellipsoid or mesh geoms"
    )


def colliding_link_geoms(model: mujoco.MjModel) -> list[int]:
    """Geoms on bodies other than the world with contype or conaffinity non-zero."""
    return [g for g in range(model.ngeom)
            if int(model.geom_bodyid[g]) != 0 and (model.geom_contype[g] != 0 or model.geom_conaffinity[g] != 0)]


def _quat_to_mat(quat) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, float))
    return mat.reshape(3, 3)


# ------------------------------------------------------------------------------ pair rules (host)

def _body_pair(a: int, b: int) -> tuple[int, int]:
    return (a, b) if a < b else (b, a)


def _parent_child(model: mujoco.MjModel, a: int, b: int) -> bool:
    """Rule (a): same weld group, or one's weld group is the weld group of the other's parent."""
    weld = model.body_weldid
    weld_a, weld_b = int(weld[a]), int(weld[b])
    parent_a, parent_b = int(weld[model.body_parentid[weld_a]]), int(weld[model.body_parentid[weld_b]])
    return weld_a == weld_b or weld_a == parent_b or weld_b == parent_a


def _mjcf_excluded(model: mujoco.MjModel) -> set[tuple[int, int]]:
    """Rule (b): body pairs of ``<contact><exclude>`` (signature = body1 << 16 | body2)."""
    signatures = np.asarray(model.exclude_signature[:model.nexclude], np.int64)
    return {_body_pair(int(s >> 16), int(s & 0xFFFF)) for s in signatures}


def _centres_host(model: mujoco.MjModel, qpos_adr, body, offset, q) -> np.ndarray:
    """Sphere centres (S, 3) in the palm frame at hand q (dof,), MuJoCo C kinematics."""
    data = mujoco.MjData(model)
    data.qpos[np.asarray(qpos_adr)] = q
    mujoco.mj_kinematics(model, data)
    rot = data.xmat[body].reshape(-1, 3, 3)
    return data.xpos[body] + np.einsum("sij,sj->si", rot, offset)


def _rest_postures(hand: Hand) -> np.ndarray:
    """(2, dof): q* and q = 0 clipped into the joint limits (rad)."""
    lower = hand.mj_model.jnt_range[np.asarray(hand.joint_ids), 0]
    upper = hand.mj_model.jnt_range[np.asarray(hand.joint_ids), 1]
    q_star = np.round(np.asarray(hand.q_star, float), 6)  # undo float32 storage when x64 is off
    return np.stack([q_star, np.clip(0.0, lower, upper)])


# ------------------------------------------------------------------------------------- building

def build_self_collision(hand: Hand) -> SelfCollisionSpheres:
    """The sphere model of ``hand``'s links and the pairs to check (host side; cached per hand).

    See the module docstring for the covers and the pair rules. Raises :class:`HandSpecError`
    when a link geom type cannot be covered.
    """
    key = (hand.spec_path, id(hand.mj_model), hand.qpos_adr, tuple(_rest_postures(hand).ravel()))
    cached = _BUILT.get(key)
    if cached is None or cached[0] is not hand.mj_model:  # the model is kept so its id stays unique
        if len(_BUILT) >= 16:
            _BUILT.pop(next(iter(_BUILT)))
        cached = _BUILT[key] = (hand.mj_model, _build(hand)[0])
    return cached[1]


_BUILT: dict = {}


def _rest_gaps(hand: Hand, geoms, candidates) -> list[dict]:
    """Real geom-geom gaps at the rest postures (q*, q = 0 clipped), MuJoCo C ``mj_geomDistance``.

    One dict per rest posture: {(geom_a, geom_b): (distance m, |u_a| (3,), |u_b| (3,))} for the
    pairs of ``geoms`` on ``candidates`` body pairs nearer than CLEARANCE_RANGE_M, with ``u_a``
    the unit direction from geom a toward geom b in a's frame (``u_b`` likewise).
    """
    model = hand.mj_model
    data = mujoco.MjData(model)
    fromto = np.zeros(6)
    pairs = [(g, h) for g, h in itertools.combinations(geoms, 2)
             if _body_pair(int(model.geom_bodyid[g]), int(model.geom_bodyid[h])) in candidates]
    gaps = []
    for q in _rest_postures(hand):
        data.qpos[np.asarray(hand.qpos_adr)] = q
        mujoco.mj_kinematics(model, data)
        found = {}
        for g, h in pairs:
            distance = mujoco.mj_geomDistance(model, data, g, h, CLEARANCE_RANGE_M, fromto)
            if distance >= CLEARANCE_RANGE_M:
                continue
            step = fromto[3:] - fromto[:3]
            direction = step / max(np.linalg.norm(step), 1e-12)
            found[(g, h)] = (float(distance),
                             np.abs(data.geom_xmat[g].reshape(3, 3).T @ direction),
                             np.abs(data.geom_xmat[h].reshape(3, 3).T @ direction))
        gaps.append(found)
    return gaps


def _cover(model: mujoco.MjModel, geoms, constraints):
    """Spheres of all ``geoms``: offsets (S, 3) body frames, radii (S,), bodies (S,), geoms (S,)."""
    offsets, radii, bodies, cover_geoms = [], [], [], []
    for geom in geoms:
        centres, radius = _geom_spheres(model, geom, constraints.get(geom, ()))
        rot = _quat_to_mat(model.geom_quat[geom])
        offsets.append(model.geom_pos[geom] + centres @ rot.T)
        radii.append(radius)
        bodies += [int(model.geom_bodyid[geom])] * len(radius)
        cover_geoms += [geom] * len(radius)
    return np.concatenate(offsets), np.concatenate(radii), np.asarray(bodies), np.asarray(cover_geoms)


def _sphere_gaps(model, qpos_adr, postures, offset, radius, body, candidates) -> list[dict]:
    """Per posture, {body pair: smallest sphere-pair clearance (m)} for the ``candidates`` pairs."""
    first, second = np.triu_indices(len(body), 1)
    pair_of = np.array([_body_pair(int(body[i]), int(body[j])) for i, j in zip(first, second)]).reshape(-1, 2)
    keep = np.array([tuple(p) in candidates for p in pair_of], bool)
    first, second, pair_of = first[keep], second[keep], pair_of[keep]
    key = pair_of[:, 0] * model.nbody + pair_of[:, 1]
    found = []
    for q in postures:
        centres = _centres_host(model, qpos_adr, body, offset, q)
        gap = np.linalg.norm(centres[first] - centres[second], axis=1) - radius[first] - radius[second]
        smallest = {}
        for k, g in zip(key, gap):
            smallest[k] = min(smallest.get(k, np.inf), g)
        found.append({(int(k) // model.nbody, int(k) % model.nbody): float(g) for k, g in smallest.items()})
    return found


def _build(hand: Hand):
    """(spheres, exclusions {rule: sorted body pairs}, box covers {geom: cells, bulges, refined})."""
    model = hand.mj_model
    geoms = colliding_link_geoms(model)
    if not geoms:
        raise HandSpecError("the hand MJCF has no colliding geoms on its links (contype/conaffinity all 0)")
    mjcf_excluded = _mjcf_excluded(model)
    excluded = {rule: set() for rule in RULES}
    candidates = set()
    for a, b in itertools.combinations(sorted({int(model.geom_bodyid[g]) for g in geoms}), 2):
        if _parent_child(model, a, b):
            excluded["parent_child"].add((a, b))
        elif (a, b) in mjcf_excluded:
            excluded["mjcf_exclude"].add((a, b))
        else:
            candidates.add((a, b))

    # Covers: start free (bulge vs count), then refine the geoms of body pairs whose spheres keep
    # less than REST_MARGIN_M (or (1 - 2 CLEARANCE_SHARE) of the real gap) at a rest posture where
    # the real geoms are CLEARANCE_FLOOR_M or more apart.
    postures = _rest_postures(hand)
    gaps = _rest_gaps(hand, geoms, candidates)
    real_gap = [{} for _ in postures]
    for k, found in enumerate(gaps):
        for (g, h), (distance, _, _) in found.items():
            pair = _body_pair(int(model.geom_bodyid[g]), int(model.geom_bodyid[h]))
            real_gap[k][pair] = min(real_gap[k].get(pair, np.inf), distance)
    rounds, constraints = {}, {}
    for _ in range(REFINE_ROUNDS):
        offset, radius, body, _ = _cover(model, geoms, constraints)
        sphere_gap = _sphere_gaps(model, hand.qpos_adr, postures, offset, radius, body, candidates)
        wrong = {pair for k, found in enumerate(sphere_gap) for pair, gap in found.items()
                 if CLEARANCE_FLOOR_M <= real_gap[k].get(pair, np.inf) < np.inf
                 and gap < min(REST_MARGIN_M, (1 - 2 * CLEARANCE_SHARE) * real_gap[k][pair])}
        if not wrong:
            break
        for pair in wrong:  # a pair still wrong after refinement asks for less each round
            rounds[pair] = rounds.get(pair, -1) + 1
        for found in gaps:
            for (g, h), (distance, u_g, u_h) in found.items():
                pair = _body_pair(int(model.geom_bodyid[g]), int(model.geom_bodyid[h]))
                if pair in wrong and distance >= CLEARANCE_FLOOR_M:
                    limit = distance * REFINE_TIGHTEN ** rounds[pair]
                    constraints.setdefault(g, []).append((u_g, limit))
                    constraints.setdefault(h, []).append((u_h, limit))
    offset, radius, body, cover_geoms = _cover(model, geoms, constraints)
    sphere_gap = _sphere_gaps(model, hand.qpos_adr, postures, offset, radius, body, candidates)
    covers = {}
    for geom in geoms:
        box = _geom_box(model, geom)
        if box is not None:
            cells = _box_cells(box[0], constraints.get(geom, ()))
            covers[geom] = {"cells": list(cells), "bulge_m": box_bulges(box[0], cells)[1].tolist(),
                            "refined": geom in constraints}

    # rule (c): some sphere pair of the two bodies overlaps at q* and at q = 0 (clipped)
    excluded["touching_at_rest"] = {pair for pair in candidates
                                    if sphere_gap[0].get(pair, np.inf) < 0 and sphere_gap[1].get(pair, np.inf) < 0}
    checked = candidates - excluded["touching_at_rest"]
    first, second = np.triu_indices(len(body), 1)
    keep = np.array([_body_pair(int(body[i]), int(body[j])) in checked for i, j in zip(first, second)], bool)
    body_finger = body_fingers(hand)
    readonly = []
    for array in (offset, radius):
        array = np.array(array, float)
        array.setflags(write=False)
        readonly.append(array)
    spheres = SelfCollisionSpheres(
        offset=readonly[0], radius=readonly[1],
        body=tuple(int(b) for b in body),
        finger=tuple(int(body_finger[b]) for b in body),
        geom=tuple(cover_geoms),
        pairs=tuple((int(i), int(j)) for i, j in zip(first[keep], second[keep])),
        excluded_body_pairs=tuple(sorted(set().union(*excluded.values()))),
    )
    return spheres, {rule: sorted(pairs) for rule, pairs in excluded.items()}, covers


def describe_self_collision(hand: Hand) -> dict:
    """A plain-dict summary of the sphere model of ``hand`` (host side).

    Keys: ``num_spheres`` S, ``num_pairs`` K, ``spheres_per_body`` {body name: count},
    ``geoms``: per covered geom its name, type, body, sphere count, radius (m) and, for box-like
    geoms, the grid ``cells`` (3,), the face bulges ``bulge_m`` e_i (3,) (m, module docstring) and
    whether the rest refinement changed it (``refined``); ``excluded``: {rule: [[body_a, body_b], ...]} by body
    names for the rules ``parent_child`` (a), ``mjcf_exclude`` (b) and ``touching_at_rest`` (c);
    ``touching_at_rest_real_gap_m``: per rule-(c) pair [body_a, body_b, d*, d0], the smallest
    distance of their REAL geoms at q* and at q = 0 (MuJoCo ``mj_geomDistance``, m; negative:
    penetration; capped at CLEARANCE_RANGE_M); ``min_pair_distance_at_rest_m``: the smallest
    checked sphere-pair clearance at q* and at q = 0.
    """
    spheres, excluded, covers = _build(hand)
    model = hand.mj_model

    def name(kind, index):
        return mujoco.mj_id2name(model, kind, index) or f"#{index}"

    def body_name(index):
        return name(mujoco.mjtObj.mjOBJ_BODY, index)

    geoms = []
    for geom in sorted(set(spheres.geom)):
        members = [k for k, g in enumerate(spheres.geom) if g == geom]
        entry = {"name": name(mujoco.mjtObj.mjOBJ_GEOM, geom), "type": mujoco.mjtGeom(int(model.geom_type[geom])).name,
                 "body": body_name(int(model.geom_bodyid[geom])), "spheres": len(members),
                 "radius_m": float(spheres.radius[members[0]])}
        entry.update(covers.get(geom, {}))
        geoms.append(entry)
    per_body = {}
    for b in spheres.body:
        per_body[body_name(b)] = per_body.get(body_name(b), 0) + 1
    touching = set(excluded["touching_at_rest"])
    gaps = _rest_gaps(hand, colliding_link_geoms(model), touching)
    real = []
    for a, b in excluded["touching_at_rest"]:
        per_posture = [min((d for (g, h), (d, _, _) in found.items()
                            if _body_pair(int(model.geom_bodyid[g]), int(model.geom_bodyid[h])) == (a, b)),
                           default=CLEARANCE_RANGE_M) for found in gaps]
        real.append([body_name(a), body_name(b)] + per_posture)
    pairs = spheres.pair_index
    rest = []
    for q in _rest_postures(hand):
        centres = _centres_host(model, hand.qpos_adr, np.asarray(spheres.body), spheres.offset, q)
        gap = (np.linalg.norm(centres[pairs[:, 0]] - centres[pairs[:, 1]], axis=1)
               - spheres.radius[pairs[:, 0]] - spheres.radius[pairs[:, 1]])
        rest.append(float(gap.min()) if len(gap) else float("inf"))
    return {
        "hand": hand.name,
        "num_spheres": spheres.num_spheres,
        "num_pairs": spheres.num_pairs,
        "spheres_per_body": per_body,
        "geoms": geoms,
        "excluded": {rule: [[body_name(a), body_name(b)] for a, b in pairs_] for rule, pairs_ in excluded.items()},
        "touching_at_rest_real_gap_m": real,
        "min_pair_distance_at_rest_m": {"q_star": rest[0], "q_zero": rest[1]},
    }


# ------------------------------------------------------------------------------ JAX (traceable)

def sphere_centres_world(hand: Hand, spheres: SelfCollisionSpheres, palm_pos, palm_rot, q):
    """World sphere centres (S, 3) at palm pose ``(palm_pos (3,) m, palm_rot (3, 3))`` and ``q`` (dof,) rad.

    ``c_world = palm_pos + palm_rot @ (xpos_b + xmat_b @ offset)`` with the MJX body frames of
    :func:`hands.kinematics.forward` (palm frame), as :func:`hands.kinematics.link_points` does.
    In the dtype of ``q``.
    """
    data = forward(hand, q)
    dtype = data.xpos.dtype
    body = np.asarray(spheres.body)
    offset = jnp.asarray(spheres.offset, dtype)
    centres = data.xpos[body] + jnp.einsum("sij,sj->si", data.xmat[body], offset)
    palm_pos, palm_rot = jnp.asarray(palm_pos, dtype), jnp.asarray(palm_rot, dtype)
    return palm_pos + centres @ palm_rot.T


def pair_distances(centres, spheres: SelfCollisionSpheres):
    """Signed clearance (K,) of the checked pairs: ``|c_a - c_b| - r_a - r_b`` (m; < 0: overlap).

    ``centres``: (S, 3) sphere centres in any one frame (world or palm: the result is the same).
    Gradient-safe (finite derivatives even for coincident centres); in the dtype of ``centres``.
    """
    centres = jnp.asarray(centres)
    pairs = spheres.pair_index
    radius = jnp.asarray(spheres.radius, centres.dtype)
    gap = safe_norm(centres[pairs[:, 0]] - centres[pairs[:, 1]])
    return gap - radius[pairs[:, 0]] - radius[pairs[:, 1]]


# ----------------------------------------------------------------------------- MuJoCo C (host)

@functools.lru_cache(maxsize=16)
def _self_contact_model(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of ``model`` in which every colliding link geom collides with every other one."""
    copied = copy.deepcopy(model)
    links = np.zeros(copied.ngeom, bool)
    links[colliding_link_geoms(model)] = True
    copied.geom_contype[:] = np.where(links, 1, 0)
    copied.geom_conaffinity[:] = np.where(links, 1, 0)
    bodies = np.zeros(copied.nbody, bool)
    bodies[copied.geom_bodyid[links]] = True
    copied.body_contype[:] = np.where(bodies, 1, 0)  # the broad phase filters on these body unions
    copied.body_conaffinity[:] = np.where(bodies, 1, 0)
    copied.geom_margin[:] = 0.0
    copied.geom_gap[:] = 0.0
    # contacts on, MuJoCo's parent filter off: the exclusions are applied on the contacts below
    copied.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    copied.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    return copied


def _exclusion_mask(hand: Hand, exclude) -> np.ndarray:
    """(nbody, nbody) bool: True for excluded body pairs (ids or names), symmetric."""
    model = hand.mj_model
    if exclude is None:
        exclude = build_self_collision(hand).excluded_body_pairs
    mask = np.zeros((model.nbody, model.nbody), bool)
    for pair in exclude:
        ids = []
        for body in pair:
            index = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body) if isinstance(body, str) else int(body)
            if not 0 <= index < model.nbody:
                names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(model.nbody)]
                raise OptionError(f"body {body!r} not in hand {hand.name!r}; bodies: {', '.join(names)}")
            ids.append(index)
        mask[ids[0], ids[1]] = mask[ids[1], ids[0]] = True
    return mask


def self_penetration_mujoco(hand: Hand, q_batch, *, exclude=None):
    """Deepest link-link penetration of the real geoms for each configuration (MuJoCo C, host side).

    ``q_batch``: (B, dof) hand q (rad); one (dof,) counts as B = 1. ``exclude``: body pairs (ids or names) whose
    contacts are ignored; None: those of :func:`build_self_collision` (``excluded_body_pairs``).
    Runs ``mj_kinematics`` + ``mj_collision`` on a copy of ``hand.mj_model`` in which all colliding
    link geoms collide with each other (margin 0, MuJoCo's parent filter off: ``exclude`` decides);
    MuJoCo itself still skips geoms of one weld group and the MJCF's ``<contact><exclude>`` pairs.
    The palm pose does not matter (palm frame). About 20-35 us per configuration (built-in hands).

    Returns ``(depth (B,) m >= 0, worst_pair)``: ``worst_pair[b]`` = (body_a_name, body_b_name) of
    the deepest contact, or None when no non-excluded geoms penetrate (depth 0).
    """
    q_batch = np.atleast_2d(np.asarray(q_batch, float))
    if q_batch.shape[1] != hand.dof:
        raise OptionError(f"q_batch must have shape (B, {hand.dof}) for hand {hand.name!r}, got {q_batch.shape}")
    model = _self_contact_model(hand.mj_model)
    data = mujoco.MjData(model)
    mask = _exclusion_mask(hand, exclude)
    geom_body = np.asarray(model.geom_bodyid)
    adr = np.asarray(hand.qpos_adr)
    depth, worst = np.zeros(len(q_batch)), [None] * len(q_batch)
    for b, q in enumerate(q_batch):
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        if data.ncon == 0:
            continue
        contact = data.contact
        body_a, body_b = geom_body[contact.geom1], geom_body[contact.geom2]
        penetration = np.where(mask[body_a, body_b], 0.0, -np.asarray(contact.dist))
        k = int(np.argmax(penetration))
        if penetration[k] > 0:
            depth[b] = penetration[k]
            worst[b] = (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(body_a[k])),
                        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(body_b[k])))
    return depth, worst
