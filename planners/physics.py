"""The MuJoCo scene that validates a grasp, and batched rollouts in it (issue 10, "Scene", "Speed").

Scene (built with ``mujoco.MjSpec`` from the hand's own MJCF; :func:`build_scene`):
* the palm body gets a free joint and is carried by a mocap body (``gpis_palm_target``) through a
  weld equality (identity relative pose, ``solref = (weld_timeconst, 1)``). The palm is a real
  dynamic body, so fingers moving with it have real velocities and can lift an object by friction
  (a palm that was itself a mocap body would teleport its fingers: friction would not see it move);
* the finger joints keep their MJCF position servos (``kp`` and force limits stated in the MJCF
  headers); a hand joint without one gets a position servo of ``servo_kp`` N m/rad, force limit
  ``servo_force`` N m, ctrlrange = its joint range;
* every colliding hand geom collides with every other one AND with the object (``contype =
  conaffinity = 1``; the hand MJCFs keep links apart only from objects). Only the body pairs that
  touch by design are excluded (``<exclude>``): exactly :func:`hands.collision.build_self_collision`'s
  ``excluded_body_pairs`` (parent-child on weld groups, the MJCF's own excludes, pairs overlapping at
  q* and at q = 0), the rules the planner's self-collision check uses;
* the object is a free body (frame at its centre of mass, world axes at rest), collision geometry
  the convex pieces of its mesh (:func:`planners.convex.convex_pieces`), mass ``object_mass`` kg
  (or volume x ``object_density``), inertia of the mesh (uniform density);
* contacts: the paper's CoF ``friction`` = 0.6 (Sec. IV-C/D), torsional ``torsional_friction`` m,
  ``condim`` 4 (or 6), MuJoCo's default solref/solimp, margin 0, on every geom of the scene;
* options: ``timestep`` (2 ms, the hand MJCFs' own), implicitfast integrator, elliptic friction
  cones with ``impratio`` 10 (no creeping slip under a steady load), Newton solver. Gravity is OFF
  in :attr:`Scene.model` and ON (-z world, ``gravity`` m/s^2) in :attr:`Scene.model_gravity`; the
  two have the same sizes, so one batched rollout can mix them.

Rollouts (:class:`Simulator`): open-loop controls per step = finger servo targets, the mocap pose
and an external force at the object's centre of mass (``xfrc_applied``). Two back ends, same
results: ``"rollout"`` (``mujoco.rollout``, MuJoCo's C++ threaded rollouts over a thread pool) and
``"loop"`` (a plain Python loop over ``mj_step``, one thread); and ``"mjx"`` (:mod:`planners.mjx_rollout`:
MuJoCo MJX, one jitted ``vmap`` over the batch on JAX's default device, float32 unless x64; its own
collision routines, so outcomes agree with the C back ends only approximately).

Frames: the world frame is the planning run's (object mesh coordinates); a palm pose maps palm to
world, ``x_world = palm_pos + palm_rot @ x_palm`` (:mod:`hands.kinematics`). Metres, radians,
seconds, kilograms, newtons. Host side only.
"""

from __future__ import annotations

import copy
import dataclasses
import os

import mujoco
import numpy as np

from gpis_jax.errors import GraspInputError, OptionError
from hands.collision import build_self_collision
from hands.kinematics import Hand
from hands.spec import read_spec

from .config import ValidationConfig

STATE_SPEC = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
CONTROL_SPEC = int(mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED
                   | mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT)
BACKENDS = ("rollout", "loop", "mjx")
TARGET_BODY = "gpis_palm_target"
OBJECT_BODY = "gpis_object"


def _state_offsets(model: mujoco.MjModel, spec: int) -> dict:
    """{mjtState bit: (start, size)} of the components of a state vector of ``spec`` (bit order)."""
    offsets, start = {}, 0
    for bit in range(int(mujoco.mjtState.mjNSTATE)):
        flag = 1 << bit
        if spec & flag:
            size = mujoco.mj_stateSize(model, flag)
            offsets[flag] = (start, size)
            start += size
    return offsets


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A compiled validation scene (see the module docstring).

    model / model_gravity: ``MjModel`` with gravity off / on; hand: the :class:`Hand` it was built
    from; palm_body, target_mocap (mocap index), object_body (-1 without object); palm_qpos (7,),
    object_qpos (7,) qpos addresses of the two free joints (object: empty without object);
    hand_qpos (dof,) qpos addresses of the hand joints (hand-q order); hand_actuator (dof,) the
    servo of each hand joint; hand_geom, object_geom: (ngeom,) bool masks; object_mass kg;
    object_com (3,) m: the object's centre of mass in the world frame at rest; info: plain-dict facts
    of the scene for ``validation.json``.
    """

    model: mujoco.MjModel
    model_gravity: mujoco.MjModel
    hand: Hand
    palm_body: int
    target_mocap: int
    object_body: int
    palm_qpos: np.ndarray
    object_qpos: np.ndarray
    hand_qpos: np.ndarray
    hand_actuator: np.ndarray
    hand_geom: np.ndarray
    object_geom: np.ndarray
    object_mass: float
    object_com: np.ndarray
    info: dict

    @property
    def has_object(self) -> bool:
        return self.object_body >= 0

    @property
    def nstate(self) -> int:
        return mujoco.mj_stateSize(self.model, STATE_SPEC)

    @property
    def ncontrol(self) -> int:
        return mujoco.mj_stateSize(self.model, CONTROL_SPEC)

    # ------------------------------------------------------------------ state and control vectors

    def initial_state(self, palm_pos, palm_rot, q) -> np.ndarray:
        """(nstate,) full physics state at rest: palm at pose (palm_pos (3,) m, palm_rot (3, 3)), hand
        joints at ``q`` (dof,) rad, the object (if any) at its rest pose, all velocities 0."""
        data = mujoco.MjData(self.model)
        qpos = data.qpos
        qpos[self.palm_qpos[:3]] = palm_pos
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.asarray(palm_rot, float).reshape(9))
        qpos[self.palm_qpos[3:]] = quat
        qpos[self.hand_qpos] = q
        if self.has_object:
            qpos[self.object_qpos[:3]] = self.object_com
            qpos[self.object_qpos[3:]] = (1.0, 0.0, 0.0, 0.0)
        state = np.zeros(self.nstate)
        mujoco.mj_getState(self.model, data, state, STATE_SPEC)
        return state

    def qpos(self, states) -> np.ndarray:
        """(..., nq) the qpos part of full physics states (..., nstate)."""
        start, size = _state_offsets(self.model, STATE_SPEC)[int(mujoco.mjtState.mjSTATE_QPOS)]
        return np.asarray(states)[..., start:start + size]

    def time(self, states) -> np.ndarray:
        return np.asarray(states)[..., 0]

    def controls(self, hand_targets, palm_pos, palm_quat, object_force) -> np.ndarray:
        """(B, T, ncontrol) control vectors from per-step hand servo targets (B, T, dof) rad, mocap
        palm positions (B, T, 3) m and quaternions (B, T, 4) (w, x, y, z), and the external force on
        the object's centre of mass (B, T, 3) N (world frame; ignored without object)."""
        hand_targets = np.asarray(hand_targets, float)
        batch, steps = hand_targets.shape[:2]
        model = self.model
        out = np.zeros((batch, steps, self.ncontrol))
        offsets = _state_offsets(model, CONTROL_SPEC)
        start, size = offsets[int(mujoco.mjtState.mjSTATE_CTRL)]
        ctrl = np.zeros((batch, steps, model.nu))
        ctrl[..., self.hand_actuator] = hand_targets
        out[..., start:start + size] = ctrl
        start, _ = offsets[int(mujoco.mjtState.mjSTATE_MOCAP_POS)]
        out[..., start + 3 * self.target_mocap:start + 3 * self.target_mocap + 3] = palm_pos
        start, _ = offsets[int(mujoco.mjtState.mjSTATE_MOCAP_QUAT)]
        out[..., start + 4 * self.target_mocap:start + 4 * self.target_mocap + 4] = palm_quat
        if self.has_object:
            start, _ = offsets[int(mujoco.mjtState.mjSTATE_XFRC_APPLIED)]
            first = start + 6 * self.object_body
            out[..., first:first + 3] = object_force
        return out

    # ------------------------------------------------------------------------- measurements

    def poses(self, states):
        """Palm and object poses of full physics states (B, nstate): (palm_pos (B, 3), palm_rot
        (B, 3, 3), object_pos (B, 3), object_rot (B, 3, 3)); the object's are NaN without object."""
        qpos = self.qpos(np.atleast_2d(states))
        palm_pos, palm_rot = qpos[:, self.palm_qpos[:3]], _quat_to_mat(qpos[:, self.palm_qpos[3:]])
        if not self.has_object:
            nan = np.full((len(qpos), 3), np.nan)
            return palm_pos, palm_rot, nan, np.full((len(qpos), 3, 3), np.nan)
        return (palm_pos, palm_rot, qpos[:, self.object_qpos[:3]], _quat_to_mat(qpos[:, self.object_qpos[3:]]))

    def contacts(self, state, data: mujoco.MjData | None = None) -> dict:
        """Contacts of one state (nstate,) (``mj_kinematics`` + ``mj_collision``): ``hand_object``
        (count of hand-object contacts), ``object_depth`` (deepest hand geom inside the object, m
        >= 0), ``self_depth`` (deepest overlap of two hand geoms that are not excluded, m >= 0) and
        ``depth`` (deepest penetration of any contact, m >= 0)."""
        model = self.model
        data = data if data is not None else mujoco.MjData(model)
        mujoco.mj_setState(model, data, np.asarray(state, float), STATE_SPEC)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        result = {"hand_object": 0, "object_depth": 0.0, "self_depth": 0.0, "depth": 0.0}
        if data.ncon == 0:
            return result
        contact = data.contact
        g1, g2 = np.asarray(contact.geom1), np.asarray(contact.geom2)
        depth = np.maximum(-np.asarray(contact.dist), 0.0)
        hand_object = (self.hand_geom[g1] & self.object_geom[g2]) | (self.object_geom[g1] & self.hand_geom[g2])
        hand_hand = self.hand_geom[g1] & self.hand_geom[g2]
        result["hand_object"] = int(hand_object.sum())
        result["object_depth"] = float(depth[hand_object].max(initial=0.0))
        result["self_depth"] = float(depth[hand_hand].max(initial=0.0))
        result["depth"] = float(depth.max(initial=0.0))
        return result


def _quat_to_mat(quat) -> np.ndarray:
    quat = np.atleast_2d(np.asarray(quat, float))
    out = np.zeros((len(quat), 9))
    for i, q in enumerate(quat):
        mujoco.mju_quat2Mat(out[i], q / max(np.linalg.norm(q), 1e-12))
    return out.reshape(-1, 3, 3)


def mat_to_quat(rot) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) of rotation matrices (..., 3, 3)."""
    rot = np.asarray(rot, float)
    flat = rot.reshape(-1, 9)
    out = np.zeros((len(flat), 4))
    for i, r in enumerate(flat):
        mujoco.mju_mat2Quat(out[i], r)
    return out.reshape(rot.shape[:-2] + (4,))


# ------------------------------------------------------------------------------------- building

def _object_inertia(mesh, mass: float):
    """(centre of mass (3,) m, inertia tensor (3, 3) kg m^2 about it, world axes) of a uniform solid
    of ``mass`` kg: of the mesh when it is a watertight solid, else of its convex hull."""
    solid = mesh if mesh.is_watertight and mesh.volume > 0 else mesh.convex_hull
    return np.asarray(solid.center_mass, float), np.asarray(solid.moment_inertia, float) * (mass / solid.mass)


def object_mass(mesh, config: ValidationConfig) -> float:
    """The object's mass (kg): volume x ``object_density`` when that is > 0, else ``object_mass``."""
    if config.object_density > 0:
        solid = mesh if mesh.is_watertight and mesh.volume > 0 else mesh.convex_hull
        return float(solid.volume * config.object_density)
    return float(config.object_mass)


def _hand_servos(model: mujoco.MjModel, hand: Hand) -> dict:
    """{hand joint id: actuator id} of the MJCF's position servos on the hand joints."""
    servos = {}
    for actuator in range(model.nu):
        if model.actuator_trntype[actuator] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        joint = int(model.actuator_trnid[actuator, 0])
        is_position = (model.actuator_biastype[actuator] == mujoco.mjtBias.mjBIAS_AFFINE
                       and model.actuator_gainprm[actuator, 0] > 0
                       and np.isclose(model.actuator_biasprm[actuator, 1], -model.actuator_gainprm[actuator, 0]))
        if joint in hand.joint_ids and is_position:
            servos.setdefault(joint, actuator)
    return servos


def build_scene(hand: Hand, pieces=None, mesh=None, config: ValidationConfig = ValidationConfig()) -> Scene:
    """The validation scene of ``hand`` and an object (module docstring).

    ``pieces``: the object's convex pieces [(vertices (k, 3) m world, faces), ...]
    (:func:`planners.convex.convex_pieces`) and ``mesh`` its trimesh (for mass and inertia); both
    None: a scene without object (the rest test). Raises :class:`GraspInputError` when MuJoCo rejects
    the scene.
    """
    hand_spec = read_spec(hand.spec_path)
    spec = mujoco.MjSpec.from_file(str(hand_spec.mjcf_path))
    spec.option.timestep = config.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.impratio = config.impratio
    spec.option.gravity = [0.0, 0.0, 0.0]
    friction = [config.friction, config.torsional_friction, config.rolling_friction]

    palm = spec.body(hand_spec.palm_body)
    palm.add_freejoint(name="gpis_palm_free")
    spec.worldbody.add_body(name=TARGET_BODY, mocap=True)
    weld = spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                             name1=hand_spec.palm_body, name2=TARGET_BODY)
    weld.data[:11] = [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1]  # anchor, relative pos, relative quat, torque scale
    weld.solref = [config.weld_timeconst, 1.0]

    for geom in spec.geoms:
        if geom.contype != 0 or geom.conaffinity != 0:
            geom.contype, geom.conaffinity = 1, 1
            geom.condim = config.condim
            geom.friction = friction
            geom.margin, geom.gap = 0.0, 0.0
    model = hand.mj_model
    names = {}
    for a, b in build_self_collision(hand).excluded_body_pairs:
        names[(a, b)] = (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, a),
                         mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b))
        spec.add_exclude(bodyname1=names[(a, b)][0], bodyname2=names[(a, b)][1])
    servos = _hand_servos(model, hand)
    added = []
    for k, joint in enumerate(hand.joint_ids):
        if joint in servos:
            continue
        name = hand.joint_names[k]
        actuator = spec.add_actuator(name=f"gpis_servo_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_position(kp=config.servo_kp)
        actuator.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        actuator.forcerange = [-config.servo_force, config.servo_force]
        actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        actuator.ctrlrange = model.jnt_range[joint]
        added.append(name)

    mass, com = 0.0, np.zeros(3)
    if pieces is not None:
        mass = object_mass(mesh, config)
        com, inertia = _object_inertia(mesh, mass)
        body = spec.worldbody.add_body(name=OBJECT_BODY, pos=com)
        body.add_freejoint(name="gpis_object_free")
        body.explicitinertial = True
        body.mass = mass
        body.ipos = [0.0, 0.0, 0.0]
        body.fullinertia = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
        for i, (vertices, faces) in enumerate(pieces):
            piece = spec.add_mesh(name=f"gpis_object_piece{i}",
                                  uservert=(np.asarray(vertices, float) - com).ravel().tolist(),
                                  userface=np.asarray(faces, np.int64).ravel().tolist())
            piece.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL  # unused (explicit inertia); robust for thin pieces
            body.add_geom(name=f"gpis_object_piece{i}", type=mujoco.mjtGeom.mjGEOM_MESH,
                                 meshname=f"gpis_object_piece{i}", contype=1, conaffinity=1, condim=config.condim,
                                 friction=friction, margin=0.0, gap=0.0, mass=0.0, density=0.0,
                                 rgba=[0.9, 0.6, 0.2, 1.0])
    try:
        compiled = spec.compile()
    except Exception as error:
        raise GraspInputError(f"hand {hand.name!r}: MuJoCo cannot build the validation scene: {error}") from None

    body_id = lambda name: mujoco.mj_name2id(compiled, mujoco.mjtObj.mjOBJ_BODY, name)  # noqa: E731
    joint_id = lambda name: mujoco.mj_name2id(compiled, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
    palm_body = body_id(hand_spec.palm_body)
    object_body = body_id(OBJECT_BODY) if pieces is not None else -1
    hand_joint_ids = [joint_id(name) for name in hand.joint_names]
    actuator_of = {int(compiled.actuator_trnid[a, 0]): a for a in range(compiled.nu)
                   if compiled.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT}
    geom_body = np.asarray(compiled.geom_bodyid)
    colliding = (compiled.geom_contype != 0) | (compiled.geom_conaffinity != 0)
    hand_bodies = np.zeros(compiled.nbody, bool)
    for body in range(compiled.nbody):
        b = body
        while b > 0 and b != palm_body:
            b = int(compiled.body_parentid[b])
        hand_bodies[body] = b == palm_body
    gravity_model = copy.deepcopy(compiled)
    gravity_model.opt.gravity[:] = (0.0, 0.0, -config.gravity)
    free = lambda joint: np.arange(compiled.jnt_qposadr[joint], compiled.jnt_qposadr[joint] + 7)  # noqa: E731
    info = {
        "timestep_s": config.timestep, "integrator": "implicitfast", "cone": "elliptic", "solver": "Newton",
        "impratio": config.impratio, "iterations": int(compiled.opt.iterations),
        "friction": friction, "condim": config.condim, "contact_solref": [0.02, 1.0],
        "contact_solimp": [0.9, 0.95, 0.001], "weld_solref": [config.weld_timeconst, 1.0],
        "gravity_m_s2": config.gravity,
        "palm": "free body welded to a mocap body",
        "servo_kp": [float(compiled.actuator_gainprm[actuator_of[j], 0]) for j in hand_joint_ids],
        "servo_force_limit": [float(compiled.actuator_forcerange[actuator_of[j], 1]) for j in hand_joint_ids],
        "servos_added": added,
        "excluded_body_pairs": sorted([list(pair) for pair in names.values()]),
        "object_mass_kg": mass, "object_pieces": 0 if pieces is None else len(pieces),
        "nbody": int(compiled.nbody), "ngeom": int(compiled.ngeom),
    }
    return Scene(
        model=compiled, model_gravity=gravity_model, hand=hand, palm_body=palm_body,
        target_mocap=int(compiled.body_mocapid[body_id(TARGET_BODY)]), object_body=object_body,
        palm_qpos=free(joint_id("gpis_palm_free")),
        object_qpos=free(joint_id("gpis_object_free")) if pieces is not None else np.zeros(0, int),
        hand_qpos=np.asarray([compiled.jnt_qposadr[j] for j in hand_joint_ids]),
        hand_actuator=np.asarray([actuator_of[j] for j in hand_joint_ids]),
        hand_geom=colliding & hand_bodies[geom_body], object_geom=colliding & (geom_body == object_body),
        object_mass=mass, object_com=np.asarray(com, float), info=info,
    )


# ------------------------------------------------------------------------------------ rollouts

class Simulator:
    """Batched open-loop rollouts in a :class:`Scene` (module docstring): ``backend`` "rollout"
    (``mujoco.rollout`` on ``threads`` threads; 0: all CPU cores), "loop" (Python, one thread) or
    "mjx" (MJX on JAX's default device; ``threads`` unused)."""

    def __init__(self, scene: Scene, backend: str = "rollout", threads: int = 0):
        if backend not in BACKENDS:
            raise OptionError(f"backend {backend!r} unknown; backends: {', '.join(BACKENDS)}")
        self.scene, self.backend = scene, backend
        self.threads = max(1, threads or os.cpu_count() or 1) if backend == "rollout" else 1
        self._datas = [mujoco.MjData(scene.model) for _ in range(self.threads)]
        self._pool = self._mjx = None
        if backend == "mjx":
            from .mjx_rollout import MjxRollouts

            self._mjx = MjxRollouts(scene.model, scene.model_gravity, _state_offsets(scene.model, STATE_SPEC),
                                    _state_offsets(scene.model, CONTROL_SPEC))
        if backend == "rollout":
            from mujoco import rollout

            self._pool = rollout.Rollout(nthread=self.threads) if self.threads > 1 else None
        self.steps = 0  # simulated steps so far (all rollouts)

    def close(self):
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def run(self, gravity, states, controls) -> np.ndarray:
        """Final states (B, nstate) after ``controls`` (B, T, ncontrol) from ``states`` (B, nstate);
        ``gravity`` (B,) bool picks :attr:`Scene.model_gravity` for a rollout, else :attr:`Scene.model`.
        The solver's warm start begins at zero in every call (deterministic for a given split)."""
        states, controls = np.asarray(states, float), np.asarray(controls, float)
        batch, steps = controls.shape[:2]
        if batch == 0:
            return states.copy()
        self.steps += batch * steps
        if self._mjx is not None:
            return self._mjx.run(gravity, states, controls)
        models = [self.scene.model_gravity if g else self.scene.model for g in np.asarray(gravity, bool)]
        if self.backend == "rollout":
            from mujoco import rollout

            warmstart = np.zeros((batch, self.scene.model.nv))
            out = np.empty((batch, steps, states.shape[1]))
            runner = self._pool.rollout if self._pool is not None else rollout.rollout
            runner(models, self._datas, states, controls, control_spec=CONTROL_SPEC, initial_warmstart=warmstart,
                   state=out)
            return out[:, -1].copy()
        data = self._datas[0]
        final = np.empty_like(states)
        for b in range(batch):
            model = models[b]
            mujoco.mj_resetData(model, data)
            mujoco.mj_setState(model, data, states[b], STATE_SPEC)
            for t in range(steps):
                mujoco.mj_setState(model, data, controls[b, t], CONTROL_SPEC)
                mujoco.mj_step(model, data)
            mujoco.mj_getState(model, data, final[b], STATE_SPEC)
        return final


def hold_still(scene: Scene, palm_pos, palm_rot, q, seconds: float, *, gravity: bool = True,
               backend: str = "loop") -> np.ndarray:
    """The final state (nstate,) after holding the hand still for ``seconds``: palm target at the pose
    (palm_pos (3,) m, palm_rot (3, 3)), servo targets = the initial joint angles ``q`` (dof,) rad,
    no external force; with gravity (-z) or without. The stability check of the scene: a hand at
    rest must stay where it is."""
    steps = max(1, int(round(seconds / scene.model.opt.timestep)))
    state = scene.initial_state(palm_pos, palm_rot, q)[None]
    quat = mat_to_quat(np.asarray(palm_rot, float))
    controls = scene.controls(np.broadcast_to(np.asarray(q, float), (1, steps, len(q))),
                              np.broadcast_to(np.asarray(palm_pos, float), (1, steps, 3)),
                              np.broadcast_to(quat, (1, steps, 4)), np.zeros((1, steps, 3)))
    with Simulator(scene, backend, 1) as sim:
        return sim.run(np.array([gravity]), state, controls)[0]
