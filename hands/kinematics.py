"""The hand pytree and its kinematics through MJX (paper Sec. III-C, Appendix B).

Frames: the palm frame is the MJCF root body's frame (the root sits at the model origin, so MJX's
"world" IS the palm frame). A palm pose ``(palm_pos (3,), palm_rot (3, 3))`` maps palm to world:
``x_world = palm_pos + palm_rot @ x_palm`` (see :mod:`hands.se3`). Units: metres, radians.

Every function here takes ONE configuration (palm pose, ``q (dof,)``) and is pure, so callers
``jax.vmap`` and ``jax.jit`` it at the edge. Results are in the dtype of ``q`` (float32 or float64;
the hand's constants are cast to it). Hand q order: fingers in spec order, joints in spec order.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

with contextlib.redirect_stdout(io.StringIO()):  # mjx prints "Failed to import warp": harmless, no Warp backend
    from mujoco import mjx

from gpis_jax.errors import HandSpecError, OptionError
from gpis_jax.precision import cast_floating
from gpis_jax.safe_math import fibonacci_sphere, skew

from . import spec as hand_spec
from .spec import builtin_hands  # noqa: F401  (re-exported: load_hand accepts these names)

DEFAULT_LINK_POINT_SPACING = 0.015  # m between neighbouring link sample points (before the cap)
DEFAULT_MAX_POINTS_PER_GEOM = 64  # a geom with more points at that spacing gets a coarser one


@dataclasses.dataclass(frozen=True)
class Hand:
    """A loaded hand: MJX model, limits, q*, axes and link sample points (pytree).

    Data fields (arrays; the float ones in the default float dtype at load time, cast to the dtype
    of ``q`` by the functions below):
      model: ``mujoco.mjx.Model`` of the MJCF.
      q_lower, q_upper, q_star: (dof,) joint limits and natural posture (rad), hand-q order.
      tip_normal_axes: (n, 3) unit fingertip normal axes in the site frames.
      approach_axis, up_axis: (3,) unit palm-frame axes.
      link_point_offsets: (P, 3) link sample points in their body frames (m).

    Meta fields (static, hashable): name, finger_names (n,), finger_dof (n,), joint_names (dof,),
    joint_ids (dof,) MuJoCo joint ids, qpos_adr (dof,) qpos address of each hand joint,
    qpos_to_q (nq,) hand index of each qpos entry, tip_site_ids (n,), tip_body_ids (n,) bodies of
    the tip sites, link_point_body (P,) body id of each link point, link_point_is_tip (P,) True
    for points on a fingertip (distal) body, i.e. a body welded to a tip site's body,
    link_point_finger (P,) finger index of each point (-1 for the palm and bodies welded to it),
    mj_model (host ``mujoco.MjModel`` for C-side checks, physics and rendering; treat it as
    read-only), spec_path (str).
    """

    model: mjx.Model
    q_lower: jax.Array
    q_upper: jax.Array
    q_star: jax.Array
    tip_normal_axes: jax.Array
    approach_axis: jax.Array
    up_axis: jax.Array
    link_point_offsets: jax.Array
    name: str
    finger_names: tuple[str, ...]
    finger_dof: tuple[int, ...]
    joint_names: tuple[str, ...]
    joint_ids: tuple[int, ...]
    qpos_adr: tuple[int, ...]
    qpos_to_q: tuple[int, ...]
    tip_site_ids: tuple[int, ...]
    tip_body_ids: tuple[int, ...]
    link_point_body: tuple[int, ...]
    link_point_is_tip: tuple[bool, ...]
    link_point_finger: tuple[int, ...]
    mj_model: mujoco.MjModel
    spec_path: str

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def n_fingers(self) -> int:
        return len(self.finger_names)

    @property
    def finger_slices(self) -> tuple[slice, ...]:
        """Slice of hand q (and of the finger columns of J_k) owned by each finger."""
        ends = np.cumsum((0,) + self.finger_dof)
        return tuple(slice(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:]))

    @property
    def finger_of_joint(self) -> np.ndarray:
        """(dof,) int: the finger index of each joint in hand-q order."""
        return np.repeat(np.arange(self.n_fingers), self.finger_dof)

    @property
    def finger_joint_mask(self) -> np.ndarray:
        """(n, dof) bool: True where joint k belongs to finger i (the block structure of Eq. 49)."""
        mask = np.zeros((self.n_fingers, self.dof), bool)
        for i, part in enumerate(self.finger_slices):
            mask[i, part] = True
        return mask


jax.tree_util.register_dataclass(
    Hand,
    data_fields=["model", "q_lower", "q_upper", "q_star", "tip_normal_axes", "approach_axis", "up_axis",
                 "link_point_offsets"],
    meta_fields=["name", "finger_names", "finger_dof", "joint_names", "joint_ids", "qpos_adr", "qpos_to_q",
                 "tip_site_ids", "tip_body_ids", "link_point_body", "link_point_is_tip",
                 "link_point_finger", "mj_model", "spec_path"],
)


# ----------------------------------------------------------------------------- loading (host side)

def _quat_to_mat(quat) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, float))
    return mat.reshape(3, 3)


def _count(length: float, spacing: float) -> int:
    return max(2, int(np.ceil(length / spacing)) + 1)


def _box_points(half, spacing):
    axes = [np.linspace(-h, h, _count(2 * h, spacing)) for h in half]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    on_surface = np.any(np.isclose(np.abs(grid), half, rtol=0, atol=1e-12), axis=1)
    return grid[on_surface]


def _ring(radius, z, spacing):
    count = max(8, int(np.ceil(2 * np.pi * radius / spacing)))
    angle = np.arange(count) * (2 * np.pi / count)
    return np.stack([radius * np.cos(angle), radius * np.sin(angle), np.full(count, z)], 1)


def _capsule_points(radius, half_length, spacing):
    heights = np.linspace(-half_length, half_length, _count(2 * half_length, spacing))
    rings = [_ring(radius, z, spacing) for z in heights]
    latitudes = np.linspace(0, np.pi / 2, _count(np.pi / 2 * radius, spacing))[1:-1]
    for side in (-1.0, 1.0):
        rings += [_ring(radius * np.cos(a), side * (half_length + radius * np.sin(a)), spacing) for a in latitudes]
        rings.append(np.array([[0.0, 0.0, side * (half_length + radius)]]))
    return np.concatenate(rings)


def _cylinder_points(radius, half_length, spacing):
    heights = np.linspace(-half_length, half_length, _count(2 * half_length, spacing))
    rings = [_ring(radius, z, spacing) for z in heights]
    for side in (-1.0, 1.0):
        rings += [_ring(r, side * half_length, spacing) for r in np.linspace(0, radius, _count(radius, spacing))[1:-1]]
        rings.append(np.array([[0.0, 0.0, side * half_length]]))
    return np.concatenate(rings)


def _geom_points(model: mujoco.MjModel, geom: int, spacing: float) -> np.ndarray:
    """Surface sample points of one geom in its geom frame."""
    kind, size = int(model.geom_type[geom]), model.geom_size[geom]
    types = mujoco.mjtGeom
    if kind == types.mjGEOM_BOX:
        return _box_points(size, spacing)
    if kind == types.mjGEOM_CAPSULE:
        return _capsule_points(size[0], size[1], spacing)
    if kind == types.mjGEOM_CYLINDER:
        return _cylinder_points(size[0], size[1], spacing)
    if kind in (types.mjGEOM_SPHERE, types.mjGEOM_ELLIPSOID):
        radii = np.full(3, size[0]) if kind == types.mjGEOM_SPHERE else size
        count = max(12, int(np.ceil(4 * np.pi * np.max(radii) ** 2 / spacing**2)))
        return fibonacci_sphere(count) * radii
    if kind == types.mjGEOM_MESH:
        mesh = int(model.geom_dataid[geom])
        start, count = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        return np.asarray(model.mesh_vert[start:start + count], float)
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom) or f"#{geom}"
    raise HandSpecError(
        f"geom {name!r} of type {types(kind).name} cannot be sampled; hand links must be "
        f"box, capsule, cylinder, sphere, ellipsoid or mesh geoms"
    )


def _link_points(model: mujoco.MjModel, spacing: float, max_per_geom: int):
    """Sample points on every colliding link geom, in body frames: (P, 3) offsets, (P,) body ids."""
    offsets, bodies = [], []
    for geom in range(model.ngeom):
        body = int(model.geom_bodyid[geom])
        if body == 0 or (model.geom_contype[geom] == 0 and model.geom_conaffinity[geom] == 0):
            continue
        step = spacing
        points = _geom_points(model, geom, step)
        while len(points) > max_per_geom and model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_MESH:
            step *= 1.15
            points = _geom_points(model, geom, step)
        if len(points) > max_per_geom:  # meshes: keep an even subset of the vertices
            points = points[np.linspace(0, len(points) - 1, max_per_geom).round().astype(int)]
        rot = _quat_to_mat(model.geom_quat[geom])
        offsets.append(model.geom_pos[geom] + points @ rot.T)
        bodies.append(np.full(len(points), body))
    if not offsets:
        raise HandSpecError("the hand MJCF has no colliding geoms on its links (contype/conaffinity all 0)")
    return np.concatenate(offsets), np.concatenate(bodies)


def fingertip_mask(model: mujoco.MjModel, tip_body_ids, bodies) -> np.ndarray:
    """(len(bodies),) bool: True for bodies welded to a fingertip site's body (the distal links)."""
    tip_welds = {int(model.body_weldid[b]) for b in tip_body_ids}
    return np.array([int(model.body_weldid[b]) in tip_welds for b in bodies], bool)


class BodyPoints(NamedTuple):
    """Points fixed on hand bodies: offset (P, 3) metres in the body frames (data); body (P,) MuJoCo
    body ids (static: a tuple, so it is pytree metadata)."""

    offset: jax.Array
    body: tuple[int, ...]


jax.tree_util.register_pytree_node(
    BodyPoints, lambda p: ((p.offset,), p.body), lambda body, children: BodyPoints(children[0], body))


def sample_body_points(hand: "Hand", spacing: float, max_per_geom: int, *, fingertips: bool = True) -> BodyPoints:
    """Surface sample points of the hand's colliding link geoms, ``spacing`` metres apart (at most
    ``max_per_geom`` per geom), as for the link points; without the fingertip (distal) bodies'
    points unless ``fingertips`` (host side)."""
    model = hand.mj_model
    offsets, bodies = _link_points(model, spacing, max_per_geom)
    if not fingertips:
        keep = ~fingertip_mask(model, hand.tip_body_ids, bodies)
        offsets, bodies = offsets[keep], bodies[keep]
    return BodyPoints(offset=np.asarray(offsets, float), body=tuple(int(b) for b in bodies))


def _subtree(model: mujoco.MjModel, root: int) -> set[int]:
    inside = {root}
    for body in range(root + 1, model.nbody):  # MuJoCo orders bodies depth-first: parents first
        if int(model.body_parentid[body]) in inside:
            inside.add(body)
    return inside


def _finger_of_body(model: mujoco.MjModel, first_joints) -> np.ndarray:
    """(nbody,) index of the finger whose first joint (``first_joints``: one MuJoCo joint id per finger)
    moves each body, -1 for the palm and the bodies welded to it."""
    body_finger = np.full(model.nbody, -1)
    for i, joint in enumerate(first_joints):
        body_finger[list(_subtree(model, int(model.jnt_bodyid[joint])))] = i
    return body_finger


def body_fingers(hand: "Hand") -> np.ndarray:
    """(nbody,) finger index of each body of ``hand`` (-1: the palm and bodies welded to it), the map
    behind ``Hand.link_point_finger``."""
    return _finger_of_body(hand.mj_model, [hand.joint_ids[part.start] for part in hand.finger_slices])


def load_hand(name_or_path, *, link_point_spacing: float = DEFAULT_LINK_POINT_SPACING,
              max_points_per_geom: int = DEFAULT_MAX_POINTS_PER_GEOM) -> Hand:
    """Load a built-in hand (``"dora"``, ``"allegro"``, ``"leap"``) or a spec TOML path.

    Validates spec and MJCF on the host (:class:`HandSpecError` on any problem), puts the model on
    the device with ``mujoco.mjx.put_model`` and samples link points: about ``link_point_spacing``
    metres apart on every colliding geom, at most ``max_points_per_geom`` per geom.

    Loading the same unchanged files again returns the same :class:`Hand` object: its static
    metadata (which holds the host ``MjModel``) is then equal, so jitted planners compiled for it
    are reused instead of compiled again.
    """
    spec_path = hand_spec.resolve_spec_path(name_or_path).resolve()
    mjcf_path = hand_spec.read_spec(spec_path).mjcf_path
    stamps = tuple(path.stat().st_mtime_ns if path.exists() else -1 for path in (spec_path, Path(mjcf_path)))
    return _load_hand_cached(str(spec_path), stamps, float(link_point_spacing), int(max_points_per_geom),
                             bool(jax.config.x64_enabled))


@functools.lru_cache(maxsize=32)
def _load_hand_cached(spec_path: str, stamps, link_point_spacing, max_points_per_geom, x64) -> Hand:
    spec, model = hand_spec.load_spec(spec_path)
    if link_point_spacing <= 0 or max_points_per_geom < 1:
        raise HandSpecError(
            f"link_point_spacing must be > 0 and max_points_per_geom >= 1, "
            f"got {link_point_spacing}, {max_points_per_geom}"
        )
    joint_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in spec.joint_names]
    qpos_adr = tuple(int(model.jnt_qposadr[j]) for j in joint_ids)
    qpos_to_q = [0] * model.nq
    for k, adr in enumerate(qpos_adr):
        qpos_to_q[adr] = k
    site_ids = tuple(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f.tip_site) for f in spec.fingers)
    tip_bodies = tuple(int(model.site_bodyid[s]) for s in site_ids)

    offsets, point_body = _link_points(model, link_point_spacing, max_points_per_geom)
    is_tip = tuple(bool(t) for t in fingertip_mask(model, tip_bodies, point_body))
    body_finger = _finger_of_body(model, [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, finger.joints[0])
                                          for finger in spec.fingers])
    try:
        # this process's own first device: under jax.distributed, jax.devices()[0] (MJX's default) may
        # belong to another host, and arrays there cannot be read here
        mjx_model = mjx.put_model(model, device=jax.local_devices()[0])
    except Exception as error:  # MJX rejects some MJCF features
        raise HandSpecError(f"hand {spec.name!r}: MJX cannot use {spec.mjcf_path}: {error}") from None

    def array(values):
        return jnp.asarray(np.asarray(values, float), dtype=jnp.result_type(float))

    return Hand(
        model=mjx_model,
        q_lower=array(model.jnt_range[joint_ids, 0]),
        q_upper=array(model.jnt_range[joint_ids, 1]),
        q_star=array(spec.q_star),
        tip_normal_axes=array([f.tip_normal_axis for f in spec.fingers]),
        approach_axis=array(spec.approach_axis),
        up_axis=array(spec.up_axis),
        link_point_offsets=array(offsets),
        name=spec.name,
        finger_names=tuple(f.name for f in spec.fingers),
        finger_dof=tuple(len(f.joints) for f in spec.fingers),
        joint_names=spec.joint_names,
        joint_ids=tuple(int(j) for j in joint_ids),
        qpos_adr=qpos_adr,
        qpos_to_q=tuple(qpos_to_q),
        tip_site_ids=site_ids,
        tip_body_ids=tip_bodies,
        link_point_body=tuple(int(b) for b in point_body),
        link_point_is_tip=is_tip,
        link_point_finger=tuple(int(body_finger[b]) for b in point_body),
        mj_model=model,
        spec_path=str(spec.spec_path),
    )


# ------------------------------------------------------------------------ kinematics (traceable)

def _float(q):
    q = jnp.asarray(q)
    return q if jnp.issubdtype(q.dtype, jnp.floating) else q.astype(jnp.result_type(float))


def forward(hand: Hand, q) -> mjx.Data:
    """MJX kinematics (``mujoco.mjx.kinematics``) at hand joint angles ``q`` (dof,), palm frame."""
    q = _float(q)
    model = cast_floating(hand.model, q.dtype)
    data = mjx.make_data(model).replace(qpos=q[np.asarray(hand.qpos_to_q)])
    return mjx.kinematics(model, data)


def finger_fk(hand: Hand, q):
    """Fingertip site frames in the PALM frame: ``(tip_pos_palm (n, 3) m, tip_rot_palm (n, 3, 3))``.

    ``tip_rot_palm[i]`` has the site axes as columns; ``q``: (dof,) rad, hand-q order.
    """
    data = forward(hand, q)
    sites = np.asarray(hand.tip_site_ids)
    return data.site_xpos[sites], data.site_xmat[sites]


def fingertip_frames(hand: Hand, palm_pos, palm_rot, q):
    """Fingertip positions and contact normals in the WORLD frame:
    ``(tip_pos_world (n, 3), tip_normal_world (n, 3))``.

    ``tip_normal_world[i] = palm_rot @ tip_rot_palm[i] @ tip_normal_axes[i]`` (unit). palm_pos (3,) m,
    palm_rot (3, 3), q (dof,) rad.
    """
    tip_pos_palm, tip_rot_palm = finger_fk(hand, q)
    dtype = tip_pos_palm.dtype
    return _frames_to_world(hand, jnp.asarray(palm_pos, dtype), jnp.asarray(palm_rot, dtype), tip_pos_palm, tip_rot_palm)


def _frames_to_world(hand: Hand, palm_pos, palm_rot, tip_pos_palm, tip_rot_palm):
    """Palm-frame tip positions/rotations -> world tip positions and contact normals."""
    normal_palm = jnp.einsum("nij,nj->ni", tip_rot_palm, hand.tip_normal_axes.astype(tip_pos_palm.dtype))
    return palm_pos + tip_pos_palm @ palm_rot.T, normal_palm @ palm_rot.T


def _vee(skew_matrix):
    """(..., 3, 3) -> (..., 3): the vector of the antisymmetric part of a matrix."""
    s = 0.5 * (skew_matrix - jnp.swapaxes(skew_matrix, -1, -2))
    return jnp.stack([s[..., 2, 1], s[..., 0, 2], s[..., 1, 0]], axis=-1)


JACOBIAN_METHODS = ("autodiff", "geometric")


def _finger_blocks_autodiff(hand: Hand, q):
    """Palm-frame finger blocks by ``jax.jacfwd`` through MJX: linear (n, 3, dof) = d tip_pos / dq,
    angular (n, 3, dof) = vee(dR/dq_k R^T); plus tip_pos (n, 3) and tip_rot (n, 3, 3)."""
    def fk(angles):
        frames = finger_fk(hand, angles)
        return frames, frames

    (dpos, drot), (tip_pos, tip_rot) = jax.jacfwd(fk, has_aux=True)(q)  # (n,3,dof), (n,3,3,dof)
    spin = jnp.einsum("nijk,nlj->nkil", drot, tip_rot)  # (n, dof, 3, 3): dR/dq_k R^T
    return dpos, jnp.swapaxes(_vee(spin), 1, 2), tip_pos, tip_rot


def body_joint_mask(hand: Hand) -> np.ndarray:
    """(nbody, dof) bool: True where hand joint k moves body b (its joint body is b or an ancestor)."""
    model = hand.mj_model
    joint_body = model.jnt_bodyid[np.asarray(hand.joint_ids)]
    mask = np.zeros((model.nbody, hand.dof), bool)
    for body in range(model.nbody):
        chain, b = set(), body
        while b > 0:
            chain.add(b)
            b = int(model.body_parentid[b])
        mask[body] = [int(j) in chain for j in joint_body]
    return mask


def _point_blocks(hand: Hand, data, body, points_palm):
    """Palm-frame joint Jacobians (P, 3, dof) of points ``points_palm`` (P, 3) fixed on bodies ``body``
    (P,): column k = ``axis_k x (p - anchor_k)`` for the joints that move the body, else 0."""
    joints = np.asarray(hand.joint_ids)
    dtype = points_palm.dtype
    # MJX stacks jointless bodies' (empty) anchors in the default float dtype: cast back
    axis, anchor = data.xaxis[joints].astype(dtype), data.xanchor[joints].astype(dtype)
    linear = jnp.cross(axis[None], points_palm[:, None, :] - anchor[None])  # (P, dof, 3)
    if isinstance(body, jax.Array):  # traced body ids (e.g. the pair a clearance row picked)
        mask = jnp.asarray(body_joint_mask(hand), dtype)[body]
    else:
        mask = jnp.asarray(body_joint_mask(hand)[np.asarray(body)], dtype)  # (P, dof)
    return jnp.swapaxes(linear * mask[:, :, None], 1, 2)


def _finger_blocks_geometric(hand: Hand, q):
    """Palm-frame finger blocks from MJX joint axes and anchors (what ``mj_jacSite`` computes):
    column k = ``[axis_k x (p_tip - anchor_k), axis_k]`` for the joints on the tip's chain."""
    return _finger_blocks_of_data(hand, forward(hand, q))


def _finger_blocks_of_data(hand: Hand, data):
    """:func:`_finger_blocks_geometric` of a computed kinematics pass ``data`` (palm frame)."""
    sites = np.asarray(hand.tip_site_ids)
    tip_pos, tip_rot = data.site_xpos[sites], data.site_xmat[sites]
    linear = _point_blocks(hand, data, hand.tip_body_ids, tip_pos)  # (n, 3, dof)
    axis = data.xaxis[np.asarray(hand.joint_ids)].astype(tip_pos.dtype)
    angular = jnp.broadcast_to(axis.T[None], linear.shape)
    return linear, angular, tip_pos, tip_rot


class HandPose(NamedTuple):
    """One forward-kinematics pass at a palm pose: data (``mjx.Data``, palm frame), palm_pos (3,) m,
    palm_rot (3, 3) (palm to world). Query it with :func:`points_world` and :func:`points_jacobian`."""

    data: mjx.Data
    palm_pos: jax.Array
    palm_rot: jax.Array


def pose_hand(hand: Hand, palm_pos, palm_rot, q) -> HandPose:
    """MJX kinematics at ``q`` (dof,) rad, with the palm pose, in the dtype of ``q``."""
    q = _float(q)
    data = forward(hand, q)
    dtype = data.xpos.dtype
    return HandPose(data, jnp.asarray(palm_pos, dtype), jnp.asarray(palm_rot, dtype))


def _points_palm(pose: HandPose, body, offset):
    body = body if isinstance(body, jax.Array) else np.asarray(body)
    data = pose.data
    return data.xpos[body] + jnp.einsum("pij,pj->pi", data.xmat[body], jnp.asarray(offset, data.xpos.dtype))


def points_world(pose: HandPose, body, offset):
    """World positions (P, 3) of points fixed on bodies: ``body`` (P,) ids (static numpy, or a JAX int array,
    which may be traced), ``offset`` (P, 3) m in the body frames (may be traced)."""
    return pose.palm_pos + _points_palm(pose, body, offset) @ pose.palm_rot.T


def pose_fingertip_frames(hand: Hand, pose: HandPose):
    """:func:`fingertip_frames` of a computed :class:`HandPose` (no second FK pass):
    ``(tip_pos_world (n, 3) m, tip_normal_world (n, 3))``."""
    sites = np.asarray(hand.tip_site_ids)
    return _frames_to_world(hand, pose.palm_pos, pose.palm_rot, pose.data.site_xpos[sites], pose.data.site_xmat[sites])


def points_jacobian(hand: Hand, pose: HandPose, body, offset):
    """Jacobians (P, 3, 6 + dof) of points fixed on bodies (as :func:`points_world`): the world
    velocity of each point for ``U = [v_palm, w_palm, qdot]`` (Eq. 13), i.e. blocks
    ``[I, -[p_palm_to_point]_x, palm_rot J_q]`` (as Eq. 50 for the tips), with ``J_q`` the geometric
    joint Jacobian (columns of joints that do not move the body are 0)."""
    points_palm = _points_palm(pose, body, offset)
    dtype = points_palm.dtype
    lever = points_palm @ pose.palm_rot.T  # (P, 3): palm origin to point, world axes
    joints_world = jnp.einsum("ij,pjk->pik", pose.palm_rot, _point_blocks(hand, pose.data, body, points_palm))
    eye = jnp.broadcast_to(jnp.eye(3, dtype=dtype), lever.shape + (3,))
    return jnp.concatenate([eye, -skew(lever), joints_world], axis=2)


def points_and_jacobian(hand: Hand, palm_pos, palm_rot, q, body, offset):
    """:func:`points_world` and :func:`points_jacobian` from one kinematics pass:
    ``(point_pos_world (P, 3), point_jacobian (P, 3, 6 + dof))``."""
    pose = pose_hand(hand, palm_pos, palm_rot, q)
    return points_world(pose, body, offset), points_jacobian(hand, pose, body, offset)


def hand_jacobian(hand: Hand, palm_pos, palm_rot, q, method: str = "autodiff"):
    """Hand kinematic Jacobian ``J_k`` (6n, 6 + dof) of Eq. 49, palm blocks of Eq. 50 (world frame).

    Columns: ``U = [v_palm (3), w_palm (3), qdot (dof)]`` (Eq. 13): world velocity of the palm
    origin, world angular velocity, joint rates in hand-q order. Rows: per finger ``i``
    ``[v_tip_i (3), w_tip_i (3)]``: world velocity of the tip site point and world angular velocity
    of the tip frame (twist convention [v, w], Eq. 14-15). Palm block (Eq. 50):
    ``[[I, -[p_i]x], [0, I]]`` with ``p_i = palm_rot @ tip_pos_palm_i`` the palm-origin-to-tip
    vector in world coordinates. Finger block ``J_i`` (entries of other fingers' joints are exactly
    0), by ``method`` (static):
      "autodiff": ``jax.jacfwd`` of MJX forward kinematics, the angular part from ``(dR/dq) R^T``;
      "geometric": from MJX's joint axes and anchors, ``[a_k x (p_i - o_k), a_k]`` (equal to
      float precision, several times cheaper to run and to compile).
    """
    return fingertip_frames_and_jacobian(hand, palm_pos, palm_rot, q, method)[2]


def fingertip_frames_and_jacobian(hand: Hand, palm_pos, palm_rot, q, method: str = "autodiff"):
    """:func:`fingertip_frames` and :func:`hand_jacobian` from ONE forward-kinematics pass:
    ``(tip_pos_world (n, 3), tip_normal_world (n, 3), J_k (6n, 6 + dof))``, world frame."""
    if method not in JACOBIAN_METHODS:
        raise OptionError(f"method {method!r} unknown; methods: {', '.join(JACOBIAN_METHODS)}")
    q = _float(q)
    blocks = _finger_blocks_autodiff if method == "autodiff" else _finger_blocks_geometric
    return _tip_frames_and_jacobian(hand, palm_pos, palm_rot, *blocks(hand, q))


def pose_fingertip_frames_and_jacobian(hand: Hand, pose: HandPose):
    """:func:`fingertip_frames_and_jacobian` (``method="geometric"``) of a computed :class:`HandPose`,
    so that one forward-kinematics pass serves the fingertip task, the clearance rows and the link
    points of a planning step: ``(tip_pos_world (n, 3) m, tip_normal_world (n, 3), J_k (6n, 6 + dof))``."""
    return _tip_frames_and_jacobian(hand, pose.palm_pos, pose.palm_rot, *_finger_blocks_of_data(hand, pose.data))


def _tip_frames_and_jacobian(hand: Hand, palm_pos, palm_rot, linear, angular, tip_pos_palm, tip_rot_palm):
    """World tip frames and ``J_k`` (Eq. 49-50) from the palm-frame finger blocks: linear, angular
    (n, 3, dof), tip_pos_palm (n, 3) m, tip_rot_palm (n, 3, 3)."""
    dtype = tip_pos_palm.dtype
    palm_pos, palm_rot = jnp.asarray(palm_pos, dtype), jnp.asarray(palm_rot, dtype)
    tip_pos_world, tip_normal_world = _frames_to_world(hand, palm_pos, palm_rot, tip_pos_palm, tip_rot_palm)
    mask = jnp.asarray(hand.finger_joint_mask, dtype)[:, None, :]
    linear = jnp.einsum("ij,njk->nik", palm_rot, linear) * mask
    angular = jnp.einsum("ij,njk->nik", palm_rot, angular) * mask
    lever = tip_pos_palm @ palm_rot.T  # (n, 3): p_i of Eq. 50, palm origin to tip in world axes
    n = tip_pos_palm.shape[0]
    eye = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (n, 3, 3))
    top = jnp.concatenate([eye, -skew(lever), linear], axis=2)
    bottom = jnp.concatenate([jnp.zeros_like(eye), eye, angular], axis=2)
    jacobian = jnp.concatenate([top, bottom], axis=1).reshape(6 * n, 6 + linear.shape[2])
    return tip_pos_world, tip_normal_world, jacobian


def link_points(hand: Hand, palm_pos, palm_rot, q):
    """World positions (P, 3) of the link sample points at palm pose and ``q`` (dof,).

    Point ``k`` lies on a geom of body ``hand.link_point_body[k]``; ``hand.link_point_is_tip[k]``
    tells whether that body is a fingertip (distal) body.
    """
    return pose_link_points(hand, pose_hand(hand, palm_pos, palm_rot, q))


def pose_link_points(hand: Hand, pose: HandPose):
    """:func:`link_points` of a computed :class:`HandPose` (no second FK pass): world, (P, 3) m."""
    return points_world(pose, hand.link_point_body, hand.link_point_offsets)


# --------------------------------------------------------------------------------- description

def describe_hand(hand: Hand, num_samples: int = 4096, seed: int = 0) -> dict:
    """A plain-dict summary of ``hand`` (host side, MuJoCo C kinematics).

    Per finger: joint names, limits and q* (rad); ``reach_m``: the largest palm-origin-to-tip
    distance over ``num_samples`` uniform joint samples plus q*, the limit corners and 0 (clipped);
    ``tip_along_approach_at_q_star_m``: the tip's coordinate along the approach axis at q*.
    """
    model = hand.mj_model
    data = mujoco.MjData(model)
    lower, upper = (model.jnt_range[np.asarray(hand.joint_ids), k].astype(float) for k in (0, 1))
    q_star = np.round(np.asarray(hand.q_star, float), 6)  # undo float32 storage when x64 is off
    rng = np.random.default_rng(seed)
    samples = np.concatenate([
        rng.uniform(lower, upper, size=(num_samples, hand.dof)),
        np.stack([q_star, lower, upper, np.clip(0.0, lower, upper)]),
    ])
    sites = np.asarray(hand.tip_site_ids)
    reach = np.zeros(hand.n_fingers)
    for q in samples:
        data.qpos[np.asarray(hand.qpos_adr)] = q
        mujoco.mj_kinematics(model, data)
        reach = np.maximum(reach, np.linalg.norm(data.site_xpos[sites], axis=1))
    data.qpos[np.asarray(hand.qpos_adr)] = q_star
    mujoco.mj_kinematics(model, data)
    approach = np.asarray(hand.approach_axis, float)
    along = data.site_xpos[sites] @ approach
    fingers = []
    for i, part in enumerate(hand.finger_slices):
        fingers.append({
            "name": hand.finger_names[i],
            "tip_site": mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, int(sites[i])),
            "joints": [
                {"name": hand.joint_names[k], "lower": float(lower[k]), "upper": float(upper[k]),
                 "q_star": float(q_star[k])}
                for k in range(part.start, part.stop)
            ],
            "reach_m": float(reach[i]),
            "tip_along_approach_at_q_star_m": float(along[i]),
        })
    return {
        "name": hand.name,
        "spec_path": hand.spec_path,
        "dof": hand.dof,
        "num_fingers": hand.n_fingers,
        "approach_axis": approach.tolist(),
        "up_axis": np.asarray(hand.up_axis, float).tolist(),
        "num_link_points": len(hand.link_point_body),
        "num_tip_link_points": int(sum(hand.link_point_is_tip)),
        "fingers": fingers,
    }
