"""Hand specs: a small TOML file naming the parts of an MJCF hand model, read and checked on the host.

A hand is an MJCF file plus a spec. The spec names the palm body, and per finger its joints and its
fingertip site; it gives the fingertip contact normal as an axis of the site frame, the natural
posture q* and two palm-frame axes. Joint limits come from the MJCF. Layout (every key; any other
key is an error)::

    name = "dora"                    # str
    description = "DoraHand ..."     # str, optional
    mjcf = "dora.xml"                # MJCF path, relative to this spec file
    palm_body = "palm"               # the MJCF's single root body (child of worldbody), at the
                                     # origin with identity orientation and no joint: its frame
                                     # IS the palm frame
    approach_axis = [1.0, 0.0, 0.0]  # palm frame: from the palm toward the object when grasping
    up_axis = [0.0, 0.0, 1.0]        # palm frame, orthogonal to approach_axis: roll 0 of
                                     # initial palm poses
    [[finger]]                       # one table per finger, in hand-q order
    name = "left"                    # str, unique
    joints = ["j0", "j1", "j2"]      # limited hinge joints, from the palm to the tip (chain order)
    tip_site = "left_tip"            # site on the fingertip pad
    tip_normal_axis = [0.0, 0.0, 1.0]  # site frame: from the pad INTO the object (the planner
                                     # drives it opposite to the object's outward normal)
    q_star = [0.3, 0.0, 0.4]         # natural posture of this finger (rad), inside the limits

Axes are normalised (a zero axis is an error). Hand q order = fingers in spec order, joints in spec
order. Every joint of the MJCF must belong to exactly one finger, and a finger's joints must be
exactly the joints on the kinematic chain from the palm to its tip site. Violations raise
:class:`~gpis_jax.errors.HandSpecError` with a message that says what is wrong and what is valid.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import mujoco
import numpy as np

from gpis_jax.config import check_keys
from gpis_jax.errors import HandSpecError

ASSETS_DIR = Path(__file__).resolve().parent / "assets"
_BUILTIN = ("dora", "allegro", "leap")

_TOP_KEYS = {"name": True, "description": False, "mjcf": True, "palm_body": True,
             "approach_axis": True, "up_axis": True, "finger": True}
_FINGER_KEYS = {"name": True, "joints": True, "tip_site": True, "tip_normal_axis": True, "q_star": True}
_ORTHOGONAL_TOL = 1e-6  # |approach . up| allowed after normalising
_ORIGIN_TOL = 1e-9  # palm body offset / rotation allowed at the root


@dataclasses.dataclass(frozen=True)
class FingerSpec:
    """One finger: joint names (palm to tip), tip site, unit tip normal axis (site frame), q* (rad)."""

    name: str
    joints: tuple[str, ...]
    tip_site: str
    tip_normal_axis: tuple[float, float, float]
    q_star: tuple[float, ...]


@dataclasses.dataclass(frozen=True)
class HandSpec:
    """A parsed, checked hand spec (see the module docstring). Axes are unit vectors (palm frame)."""

    name: str
    description: str
    spec_path: Path
    mjcf_path: Path
    palm_body: str
    approach_axis: tuple[float, float, float]
    up_axis: tuple[float, float, float]
    fingers: tuple[FingerSpec, ...]

    @property
    def joint_names(self) -> tuple[str, ...]:
        """All finger joints in hand-q order."""
        return tuple(j for f in self.fingers for j in f.joints)

    @property
    def q_star(self) -> tuple[float, ...]:
        """q* (rad) in hand-q order."""
        return tuple(v for f in self.fingers for v in f.q_star)

    @property
    def dof(self) -> int:
        return len(self.joint_names)


def builtin_hands() -> tuple[str, ...]:
    """Names of the hands shipped in ``hands/assets`` (``load_hand(name)`` accepts them)."""
    return _BUILTIN


def resolve_spec_path(name_or_path) -> Path:
    """The spec file of a built-in hand name, or ``name_or_path`` itself as a path (must exist)."""
    if isinstance(name_or_path, str) and name_or_path in _BUILTIN:
        return ASSETS_DIR / f"{name_or_path}.toml"
    path = Path(name_or_path)
    if not path.is_file():
        raise HandSpecError(
            f"hand spec {str(name_or_path)!r} is neither a built-in hand nor an existing file; "
            f"built-in hands: {', '.join(_BUILTIN)}"
        )
    return path.resolve()


def _where(path: Path, finger: str | None = None) -> str:
    return f"hand spec {path}" + (f", finger {finger!r}" if finger is not None else "")


def _check_keys(table: dict, allowed: dict, where: str) -> None:
    check_keys(table, list(allowed), where, error=HandSpecError)
    missing = [k for k, required in allowed.items() if required and k not in table]
    if missing:
        raise HandSpecError(f"{where}: missing key(s) {', '.join(repr(k) for k in missing)}")


def _string(value, key: str, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise HandSpecError(f"{where}: {key} must be a non-empty string, got {value!r}")
    return value


def _numbers(value, key: str, where: str) -> tuple[float, ...]:
    ok = isinstance(value, list) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value
    )
    if not ok:
        raise HandSpecError(f"{where}: {key} must be a list of finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _unit_axis(value, key: str, where: str) -> tuple[float, float, float]:
    axis = np.asarray(_numbers(value, key, where))
    if axis.shape != (3,):
        raise HandSpecError(f"{where}: {key} must have 3 components, got {len(axis)}")
    norm = float(np.linalg.norm(axis))
    if norm < 1e-12:
        raise HandSpecError(f"{where}: {key} = {list(value)} is the zero vector; give a direction")
    return tuple(float(v) for v in axis / norm)


def read_spec(path) -> HandSpec:
    """Parse and check a spec TOML file on its own (keys, types, axes, q* lengths; not the MJCF
    names: :func:`load_spec` checks those). ``path``: the spec file."""
    path = Path(path).resolve()
    if not path.is_file():
        raise HandSpecError(f"hand spec file {path} not found")
    try:
        with open(path, "rb") as stream:
            table = tomllib.load(stream)
    except tomllib.TOMLDecodeError as error:
        raise HandSpecError(f"hand spec {path} is not valid TOML: {error}") from None
    where = _where(path)
    _check_keys(table, _TOP_KEYS, where)
    name = _string(table["name"], "name", where)
    description = table.get("description", "")
    if not isinstance(description, str):
        raise HandSpecError(f"{where}: description must be a string, got {description!r}")
    mjcf_path = (path.parent / _string(table["mjcf"], "mjcf", where)).resolve()
    if not mjcf_path.is_file():
        raise HandSpecError(f"{where}: mjcf file {mjcf_path} not found (paths are relative to the spec file)")
    palm_body = _string(table["palm_body"], "palm_body", where)
    approach = _unit_axis(table["approach_axis"], "approach_axis", where)
    up = _unit_axis(table["up_axis"], "up_axis", where)
    dot = float(np.dot(approach, up))
    if abs(dot) > _ORTHOGONAL_TOL:
        raise HandSpecError(
            f"{where}: approach_axis {list(approach)} and up_axis {list(up)} are not orthogonal "
            f"(dot = {dot:.3g}); up_axis must be perpendicular to approach_axis"
        )

    fingers_table = table["finger"]
    if not isinstance(fingers_table, list) or not fingers_table or not all(isinstance(f, dict) for f in fingers_table):
        raise HandSpecError(f"{where}: give at least one [[finger]] table")
    fingers, seen_joints, seen_names, seen_sites = [], {}, set(), {}
    for index, finger in enumerate(fingers_table):
        label = finger.get("name", f"#{index}") if isinstance(finger.get("name"), str) else f"#{index}"
        fwhere = _where(path, label)
        _check_keys(finger, _FINGER_KEYS, fwhere)
        fname = _string(finger["name"], "name", fwhere)
        if fname in seen_names:
            raise HandSpecError(f"{where}: finger name {fname!r} used twice; finger names must be unique")
        seen_names.add(fname)
        joints = finger["joints"]
        if not isinstance(joints, list) or not all(isinstance(j, str) and j for j in joints):
            raise HandSpecError(f"{fwhere}: joints must be a list of joint names, got {joints!r}")
        if not joints:
            raise HandSpecError(f"{fwhere}: the finger has no joints; list its hinge joints from palm to tip")
        for joint in joints:
            if joint in seen_joints:
                raise HandSpecError(
                    f"{fwhere}: joint {joint!r} is already used by finger {seen_joints[joint]!r}; "
                    f"every joint belongs to one finger, once"
                )
            seen_joints[joint] = fname
        site = _string(finger["tip_site"], "tip_site", fwhere)
        if site in seen_sites:
            raise HandSpecError(f"{fwhere}: tip_site {site!r} is already the tip of finger {seen_sites[site]!r}")
        seen_sites[site] = fname
        q_star = _numbers(finger["q_star"], "q_star", fwhere)
        if len(q_star) != len(joints):
            raise HandSpecError(
                f"{fwhere}: q_star has {len(q_star)} value(s) but the finger has {len(joints)} joint(s)"
            )
        fingers.append(FingerSpec(
            name=fname, joints=tuple(joints), tip_site=site,
            tip_normal_axis=_unit_axis(finger["tip_normal_axis"], "tip_normal_axis", fwhere),
            q_star=q_star,
        ))
    return HandSpec(
        name=name, description=description, spec_path=path, mjcf_path=mjcf_path, palm_body=palm_body,
        approach_axis=approach, up_axis=up, fingers=tuple(fingers),
    )


def _names(model: mujoco.MjModel, kind: mujoco.mjtObj, count: int, start: int = 0) -> list[str]:
    return [mujoco.mj_id2name(model, kind, i) or f"<unnamed {i}>" for i in range(start, count)]


def _listing(names: list[str], limit: int = 40) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f", ... ({len(names)} in all)" if len(names) > limit else "") if names else "(none)"


def _chain_joints(model: mujoco.MjModel, body: int, palm: int) -> list[int]:
    """Joint ids on the path palm -> ``body`` (palm excluded), ordered from the palm outward."""
    bodies = []
    while body != palm and body != 0:
        bodies.append(body)
        body = int(model.body_parentid[body])
    if body != palm:
        return []
    joints = []
    for b in reversed(bodies):
        start, count = int(model.body_jntadr[b]), int(model.body_jntnum[b])
        joints.extend(range(start, start + count))
    return joints


def check_model(spec: HandSpec, model: mujoco.MjModel) -> None:
    """Check the MJCF ``model`` against ``spec`` (names, root, joints, limits, q*); raise
    :class:`HandSpecError` on the first problem."""
    where = f"hand {spec.name!r} ({spec.mjcf_path.name})"
    body_names = _names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody, start=1)
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, spec.palm_body)
    if palm < 0:
        raise HandSpecError(f"{where}: palm_body {spec.palm_body!r} not in model; bodies: {_listing(body_names)}")
    roots = [b for b in range(1, model.nbody) if model.body_parentid[b] == 0]
    root_names = [body_names[b - 1] for b in roots]
    if roots != [palm]:
        raise HandSpecError(
            f"{where}: the palm body must be the single root body under worldbody; root bodies: "
            f"{_listing(root_names)} (palm_body = {spec.palm_body!r})"
        )
    if model.body_jntnum[palm] != 0:
        raise HandSpecError(
            f"{where}: palm body {spec.palm_body!r} has a joint; the palm must be fixed (no free joint)"
        )
    if (np.abs(model.body_pos[palm]).max() > _ORIGIN_TOL
            or np.abs(model.body_quat[palm] - np.array([1.0, 0.0, 0.0, 0.0])).max() > _ORIGIN_TOL):
        raise HandSpecError(
            f"{where}: palm body {spec.palm_body!r} must sit at the origin with identity orientation "
            f"(pos {model.body_pos[palm].tolist()}, quat {model.body_quat[palm].tolist()})"
        )
    joint_names = _names(model, mujoco.mjtObj.mjOBJ_JOINT, model.njnt)
    site_names = _names(model, mujoco.mjtObj.mjOBJ_SITE, model.nsite)
    used = set()
    for finger in spec.fingers:
        fwhere = f"{where}, finger {finger.name!r}"
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, finger.tip_site)
        if site < 0:
            raise HandSpecError(f"{fwhere}: site {finger.tip_site!r} not in model; sites: {_listing(site_names)}")
        ids = []
        for joint in finger.joints:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
            if jid < 0:
                raise HandSpecError(f"{fwhere}: joint {joint!r} not in model; joints: {_listing(joint_names)}")
            if model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
                raise HandSpecError(f"{fwhere}: joint {joint!r} is not a hinge; finger joints must be hinges")
            if not model.jnt_limited[jid]:
                raise HandSpecError(f"{fwhere}: joint {joint!r} has no range; give it limited=\"true\" range=\"lo hi\"")
            lower, upper = model.jnt_range[jid]
            if not (np.isfinite(lower) and np.isfinite(upper) and lower < upper):
                raise HandSpecError(
                    f"{fwhere}: joint {joint!r} has range [{lower}, {upper}] (radians); the lower limit must be "
                    f"below the upper one: range=\"lo hi\" with lo < hi"
                )
            ids.append(jid)
        chain = _chain_joints(model, int(model.site_bodyid[site]), palm)
        if sorted(chain) != sorted(ids):
            raise HandSpecError(
                f"{fwhere}: joints {list(finger.joints)} are not the joints on the chain from the palm to "
                f"site {finger.tip_site!r}; chain joints: {_listing([joint_names[j] for j in chain])}"
            )
        if chain != ids:
            raise HandSpecError(
                f"{fwhere}: list the joints from the palm to the tip: {[joint_names[j] for j in chain]}"
            )
        for jid, joint, value in zip(ids, finger.joints, finger.q_star):
            lower, upper = model.jnt_range[jid]
            if not lower <= value <= upper:
                raise HandSpecError(
                    f"{fwhere}: q_star {value} for joint {joint!r} is outside its limits [{lower}, {upper}]"
                )
        used.update(ids)
    extra = [joint_names[j] for j in range(model.njnt) if j not in used]
    if extra:
        raise HandSpecError(
            f"{where}: MJCF joint(s) {_listing(extra)} belong to no finger; every joint must be listed "
            f"in exactly one [[finger]]"
        )


def load_spec(name_or_path) -> tuple[HandSpec, mujoco.MjModel]:
    """Read a spec (built-in name or path), load its MJCF and check both. Returns ``(spec, MjModel)``."""
    spec = read_spec(resolve_spec_path(name_or_path))
    try:
        model = mujoco.MjModel.from_xml_path(str(spec.mjcf_path))
    except ValueError as error:
        message = " ".join(str(error).split())  # MuJoCo's message spans lines; the CLI prints one
        raise HandSpecError(f"hand {spec.name!r}: MuJoCo cannot load {spec.mjcf_path}: {message}") from None
    check_model(spec, model)
    return spec, model
