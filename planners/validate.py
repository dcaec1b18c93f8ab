"""Physics validation of planned grasps (issue 10): the protocol, the outcomes, and the files.

Per grasp (palm pose, joint angles q of a sweep; every number from ``[validation]``):

1. pre-grasp: the planned palm pose backed off ``pregrasp_distance`` along the approach axis, each
   finger opened so that its fingertip moves ``open_distance`` back along its pad normal, plus what
   backing the palm off pushes that pad toward the object (``pregrasp_distance * max(0, -n . a)``
   for a pad normal n facing back toward the palm, approach axis a: the pads of wrap grasps).
   Openings are repeated minimum-norm first-order steps (``dq = -r g / |g|^2`` with ``g_k = n .
   dp_tip/dq_k`` on the remaining distance r), clipped into the joint limits. Rejected as
   ``pregrasp_penetration`` when there a hand geom is more than ``pregrasp_penetration`` (1 cm)
   inside the object or two hand links (pairs that touch by design excepted) overlap by more
   (MuJoCo's collision detection, no simulation);
2. gravity off, the palm moves to the planned pose in ``approach_s`` while the finger targets go
   from the pre-grasp opening to "ready" (each tip ``open_distance`` back along its pad normal: all
   pads the same distance from the surface, so they arrive together), then the finger servo targets
   move to the planned q plus the squeeze in ``close_s``, then ``settle_s`` still. The squeeze is
   the paper's (Sec. IV-D: 4 degrees more on the last joints; ``squeeze_deg`` on each finger's last
   joint, in its closing direction, the sign of ``g``) plus the field's (``squeeze_distance``: the
   targets of each finger moved so that its fingertip would go that far INTO the object along its
   pad normal, ``dq = +d g / |g|^2``). The paper's 4 degrees alone give the built-in hands' servos
   (kp 2-3 N m/rad) a grip of only 0.2-0.5 N per finger on a 3-finger box grasp, which drops a
   0.1 kg object at CoF 0.6 (set ``squeeze_distance = 0`` for the paper's squeeze alone);
3. test A ("lift", the paper's, Sec. IV-D): gravity on (-z), the palm lifts ``lift_height`` (10 cm)
   in ``lift_s`` (smooth-step profile) and holds ``hold_s`` (2 s);
4. test B ("push", the field's disturbance test): gravity off, the hand still, a force of
   ``push_force_per_kg`` x mass newtons on the object's centre of mass along +x, -x, +y, -y, +z,
   -z (world) in turn, each ``push_s`` (2 s) from the same fresh grasp (the state after step 2);
5. a test is ``held`` when, at its end, the object's centre moved less than ``move_tol`` (5 cm) and
   it rotated less than ``rotation_tol_deg`` (15 deg), both against its pose at pre-grasp and
   measured in the palm frame (for test B the palm holds still, so that is the world frame; for
   test A it subtracts the lift). Otherwise ``dropped`` when no hand geom touches the object,
   else ``slipped``. A rollout whose state turns non-finite, that MuJoCo resets (bad acceleration),
   or with a contact deeper than ``unstable_depth`` at a check (every ``check_s``) is ``unstable``;
   one whose object is out of reach (moved beyond ``move_tol`` and touching nothing) at a check is
   ``dropped`` then and simulated no further.

Outcome of a grasp: ``pregrasp_penetration``; else ``unstable`` if any rollout was; else ``held``
if every test that ran held (A and all six directions of B); else ``dropped`` if any test dropped
the object; else ``slipped``. Never is an unstable or rejected grasp counted as held.

Compute apart from files: :func:`validate_grasps` (a scene and arrays in, arrays out),
:func:`validate_sweep` (reads a sweep directory, returns :class:`ValidationRun`),
:func:`validate_sweep_grasps` (the same for an in-memory sweep, :func:`sweep_grasps`; the tables use
it), :func:`rollout_trajectory` (the recorded states of one grasp's rollout, for a video),
:func:`write_validation` (``validation.json`` + ``validation.npz``, atomically, never over an
existing result without ``force``). Frames: the planning run's world frame; metres, radians
(``_deg``: degrees), seconds.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from gpis_jax import files
from gpis_jax.errors import GraspInputError, ValidationError

from .config import ValidationConfig
from .physics import Scene, Simulator, mat_to_quat

OUTCOMES = ("held", "slipped", "dropped", "pregrasp_penetration", "unstable")
HELD, SLIPPED, DROPPED, PREGRASP_PENETRATION, UNSTABLE = range(len(OUTCOMES))
NOT_RUN = -1  # a test that was not run (not selected, or the grasp was rejected at pre-grasp)
PUSH_DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
PUSH_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")
VALIDATION_FILES = ("validation.json", "validation.npz")
GRASP_SELECTIONS = ("feasible", "converged", "feasible_or_converged", "all")
PHASES = ("pregrasp", "approach", "close", "settle", "lift", "hold") + tuple(f"push {d}" for d in PUSH_NAMES)


# ------------------------------------------------------------------------------ pre-grasp (host)

def _tip_kinematics(hand, q, normals=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One MuJoCo C kinematics pass at q (dof,), palm frame: (dof,) g_k = n_i . d p_tip_i / d q_k for
    the finger i owning joint k, (n, 3) the pad normals n_i at q and (n, 3) the fingertip site
    positions (m). ``normals`` (n, 3): project the Jacobians on these instead of the pads' own."""
    fixed = None if normals is None else np.asarray(normals, float)
    model = hand.mj_model
    data = mujoco.MjData(model)
    data.qpos[np.asarray(hand.qpos_adr)] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    dofs = np.asarray([model.jnt_dofadr[j] for j in hand.joint_ids])
    axes = np.asarray(hand.tip_normal_axes, float)
    gradient, pad_normals = np.zeros(hand.dof), np.zeros((hand.n_fingers, 3))
    jacobian = np.zeros((3, model.nv))
    for i, part in enumerate(hand.finger_slices):
        site = hand.tip_site_ids[i]
        mujoco.mj_jacSite(model, data, jacobian, None, site)
        pad_normals[i] = data.site_xmat[site].reshape(3, 3) @ axes[i]
        direction = pad_normals[i] if fixed is None else fixed[i]
        gradient[part] = direction @ jacobian[:, dofs[part]]
    positions = np.array([data.site_xpos[site] for site in hand.tip_site_ids])
    return gradient, pad_normals, positions


def _open_fingers(hand, q, normals, start, distance, lower, upper, iterations: int = 6) -> np.ndarray:
    """(dof,) joint angles that move fingertip i ``distance[i]`` m back along ``normals[i]``, its pad
    normal AT q, from ``start[i]`` (its position at q; palm frame): repeated minimum-norm first-order
    steps ``dq = -r g / |g|^2`` on the remaining distance r, measured along that fixed normal, clipped
    into the joint limits [lower, upper]."""
    q_open = np.asarray(q, float).copy()
    for _ in range(iterations):
        gradient, _, positions = _tip_kinematics(hand, q_open, normals)  # the motion along the FIXED normals at q
        backed = np.einsum("ij,ij->i", start - positions, normals)
        for i, part in enumerate(hand.finger_slices):
            g = gradient[part]
            norm2 = float(g @ g)
            if norm2 > 1e-8:  # the finger can move its tip along the pad normal at all
                q_open[part] -= (distance[i] - backed[i]) * g / norm2
        q_open = np.clip(q_open, lower, upper)
    return q_open


class PreGrasp(NamedTuple):
    """Where one grasp's execution starts and what its finger servos aim at (module docstring,
    steps 1-2). palm_pos (3,) m: the backed-off palm; q_open (dof,) rad: the fingers at pre-grasp;
    q_ready (dof,): the fingers when the palm reaches the planned pose (each tip ``open_distance``
    back along its pad normal); q_target (dof,): planned q plus the squeeze. palm_pos in the world
    frame, joint angles in radians (hand-q order)."""

    palm_pos: np.ndarray
    q_open: np.ndarray
    q_ready: np.ndarray
    q_target: np.ndarray


def pregrasp(hand, palm_pos, palm_rot, q, config: ValidationConfig) -> PreGrasp:
    """Pre-grasp and closing targets of ONE grasp (module docstring, step 1-2).

    palm_pos (3,) m, palm_rot (3, 3), q (dof,) rad. Backing the palm off along the approach axis a
    moves a pad whose normal n faces back toward the palm (n . a < 0) INTO the object by
    ``pregrasp_distance * -(n . a)``; q_open opens each finger by that much more than
    ``open_distance``, so that no pad starts inside or on the object (wrap grasps of the 4-finger
    hands did otherwise). All targets clipped into the joint limits."""
    q = np.asarray(q, float)
    lower = hand.mj_model.jnt_range[np.asarray(hand.joint_ids), 0]
    upper = hand.mj_model.jnt_range[np.asarray(hand.joint_ids), 1]
    gradient, normals, tips = _tip_kinematics(hand, q)
    approach_palm = np.asarray(hand.approach_axis, float)
    backing = config.pregrasp_distance * np.maximum(0.0, -(normals @ approach_palm))
    q_ready = _open_fingers(hand, q, normals, tips, np.full(hand.n_fingers, config.open_distance), lower, upper)
    q_open = _open_fingers(hand, q, normals, tips, config.open_distance + backing, lower, upper)
    q_target = q.copy()
    squeeze = np.radians(config.squeeze_deg)
    for part in hand.finger_slices:
        g = gradient[part]
        norm2 = float(g @ g)
        if norm2 > 1e-8:
            q_target[part] = q[part] + config.squeeze_distance * g / norm2
        last = part.stop - 1
        q_target[last] += squeeze if gradient[last] >= 0 else -squeeze
    approach = np.asarray(palm_rot, float) @ approach_palm
    return PreGrasp(np.asarray(palm_pos, float) - config.pregrasp_distance * approach, q_open, q_ready,
                    np.clip(q_target, lower, upper))


# ---------------------------------------------------------------------------------- measurement

def _relative_motion(scene: Scene, states, reference_pos, reference_rot):
    """(displacement (B,) m, rotation (B,) deg) of the object in the palm frame against the
    reference object pose in the planned palm frame (reference_pos (B, 3), reference_rot (B, 3, 3))."""
    palm_pos, palm_rot, object_pos, object_rot = scene.poses(states)
    rel_pos = np.einsum("bji,bj->bi", palm_rot, object_pos - palm_pos)
    rel_rot = np.einsum("bji,bjk->bik", palm_rot, object_rot)
    delta = np.einsum("bji,bjk->bik", reference_rot, rel_rot)
    cos = np.clip((np.trace(delta, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return np.linalg.norm(rel_pos - reference_pos, axis=1), np.degrees(np.arccos(cos))


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class _Rollouts:
    """Rollouts of one batch that run together: their states, what they still have to do and how
    they ended (host bookkeeping for :func:`_simulate`)."""

    def __init__(self, states, gravity, total_steps, reference_pos, reference_rot):
        self.states = np.array(states, float)
        self.gravity = np.asarray(gravity, bool)
        self.total = np.asarray(total_steps, int)
        self.done = np.zeros(len(self.states), int)
        self.outcome = np.full(len(self.states), NOT_RUN)
        self.reference_pos, self.reference_rot = reference_pos, reference_rot
        self.start_time = self.states[:, 0].copy()


def _simulate(sim: Simulator, scene: Scene, rollouts: _Rollouts, control_fn, config: ValidationConfig,
              judge_drop: bool, on_chunk=None) -> None:
    """Run every rollout its ``total`` steps in chunks of ``check_s``, checking after each chunk
    (module docstring, step 5). ``control_fn(indices, first_step, steps)`` gives the controls
    (len(indices), steps, ncontrol). Sets ``rollouts.outcome`` to UNSTABLE / DROPPED where a check
    decides it; the others stay NOT_RUN for the caller to judge at the end. ``on_chunk(indices)``,
    if given, is called after each chunk with the rollouts it advanced (it only reads them)."""
    check = max(1, int(round(config.check_s / config.timestep)))
    data = mujoco.MjData(scene.model)
    while True:
        alive = np.flatnonzero((rollouts.outcome == NOT_RUN) & (rollouts.done < rollouts.total))
        if alive.size == 0:
            return
        first = rollouts.done[alive]
        steps = int(min(check, (rollouts.total[alive] - first).min()))
        # rollouts that share a first step share a control schedule position: group by it
        for start in np.unique(first):
            group = alive[first == start]
            controls = control_fn(group, int(start), steps)
            rollouts.states[group] = sim.run(rollouts.gravity[group], rollouts.states[group], controls)
            rollouts.done[group] += steps
            if on_chunk is not None:
                on_chunk(group)
        states = rollouts.states[alive]
        expected = rollouts.start_time[alive] + rollouts.done[alive] * config.timestep
        bad = ~np.all(np.isfinite(states), axis=1) | (np.abs(states[:, 0] - expected) > 0.5 * config.timestep)
        for row, index in enumerate(alive):
            if bad[row]:
                rollouts.outcome[index] = UNSTABLE
                continue
            contact = scene.contacts(states[row], data)
            if contact["depth"] > config.unstable_depth:
                rollouts.outcome[index] = UNSTABLE
            elif judge_drop and contact["hand_object"] == 0:
                moved, _ = _relative_motion(scene, states[row][None], rollouts.reference_pos[index][None],
                                            rollouts.reference_rot[index][None])
                if moved[0] > config.move_tol:
                    rollouts.outcome[index] = DROPPED


def _judge(scene: Scene, rollouts: _Rollouts, config: ValidationConfig):
    """Final outcome (R,), displacement (R,) m and rotation (R,) deg of finished rollouts."""
    moved, turned = _relative_motion(scene, rollouts.states, rollouts.reference_pos, rollouts.reference_rot)
    outcome = rollouts.outcome.copy()
    data = mujoco.MjData(scene.model)
    for index in np.flatnonzero(outcome == NOT_RUN):
        contact = scene.contacts(rollouts.states[index], data)
        if moved[index] < config.move_tol and turned[index] < config.rotation_tol_deg:
            outcome[index] = HELD
        elif contact["hand_object"] == 0:
            outcome[index] = DROPPED
        else:
            outcome[index] = SLIPPED
    unstable = outcome == UNSTABLE
    return outcome, np.where(unstable, np.nan, moved), np.where(unstable, np.nan, turned)


class Validation(NamedTuple):
    """Per validated grasp (leading axis G): outcome (G,) int (index into OUTCOMES); lift (G,) int,
    lift_displacement (G,) m, lift_rotation_deg (G,); push (G, 6) int, push_displacement (G, 6) m,
    push_rotation_deg (G, 6) (directions PUSH_NAMES); tests not run are NOT_RUN / NaN.
    pregrasp_depth (G,) m (deepest hand geom in the object at pre-grasp), pregrasp_self_overlap (G,)
    m, close_displacement (G,) m (object motion in the world while closing, gravity off: the
    paper's banana failure), q_open (G, dof), q_ready (G, dof), q_target (G, dof) rad (:class:`PreGrasp`);
    timing: a dict."""

    outcome: np.ndarray
    lift: np.ndarray
    lift_displacement: np.ndarray
    lift_rotation_deg: np.ndarray
    push: np.ndarray
    push_displacement: np.ndarray
    push_rotation_deg: np.ndarray
    pregrasp_depth: np.ndarray
    pregrasp_self_overlap: np.ndarray
    close_displacement: np.ndarray
    q_open: np.ndarray
    q_ready: np.ndarray
    q_target: np.ndarray
    timing: dict


def _grasp_outcome(rejected, close_unstable, lift, push) -> int:
    if rejected:
        return PREGRASP_PENETRATION
    results = [r for r in np.concatenate([[lift], push]) if r != NOT_RUN]
    if close_unstable or UNSTABLE in results:
        return UNSTABLE
    if all(r == HELD for r in results):
        return HELD
    return DROPPED if DROPPED in results else SLIPPED


def validate_grasps(scene: Scene, palm_pos, palm_rot, q, config: ValidationConfig = ValidationConfig(),
                    *, progress=None, record=None) -> Validation:
    """Validate G grasps in ``scene`` (module docstring): palm_pos (G, 3) m, palm_rot (G, 3, 3),
    q (G, dof) rad, world frame. ``progress(done)``: called after each batch of ``config.batch``
    grasps. ``record(grasp, phase, state)``: called with the full physics state (nstate,) of grasp
    ``grasp`` at pre-grasp and after every chunk of ``check_s`` (phase one of PHASES, push branches
    ``"push +x"`` ...; see :func:`rollout_trajectory`); it only reads, the outcomes stay the same.
    Returns a :class:`Validation` (host arrays); writes nothing. Deterministic: the same inputs give
    the same outcomes (independent of ``batch`` and the back end's threads)."""
    if not scene.has_object:
        raise ValidationError("validate_grasps needs a scene with an object")
    palm_pos, palm_rot, q = (np.asarray(a, float) for a in (palm_pos, palm_rot, q))
    count, hand = len(q), scene.hand
    if palm_pos.shape != (count, 3) or palm_rot.shape != (count, 3, 3) or q.shape != (count, hand.dof):
        raise ValidationError(f"grasps must be palm_pos (G, 3), palm_rot (G, 3, 3), q (G, {hand.dof}); got "
                              f"{palm_pos.shape}, {palm_rot.shape}, {q.shape}")
    if not (np.all(np.isfinite(palm_pos)) and np.all(np.isfinite(palm_rot)) and np.all(np.isfinite(q))):
        raise ValidationError("grasps contain NaN/inf palm poses or joint angles")
    tests = config.test_names
    dt = config.timestep
    n_approach, n_close = max(1, round(config.approach_s / dt)), max(1, round(config.close_s / dt))
    n_settle = round(config.settle_s / dt)
    n_lift, n_hold, n_push = max(1, round(config.lift_s / dt)), round(config.hold_s / dt), max(1, round(config.push_s / dt))
    force = config.push_force_per_kg * scene.object_mass
    lift_axis = np.array([0.0, 0.0, 1.0])

    out = {name: np.full(count, np.nan) for name in ("lift_displacement", "lift_rotation_deg", "pregrasp_depth",
                                                    "pregrasp_self_overlap", "close_displacement")}
    out.update(outcome=np.full(count, NOT_RUN), lift=np.full(count, NOT_RUN), push=np.full((count, 6), NOT_RUN),
               push_displacement=np.full((count, 6), np.nan), push_rotation_deg=np.full((count, 6), np.nan),
               q_open=np.zeros((count, hand.dof)), q_ready=np.zeros((count, hand.dof)),
               q_target=np.zeros((count, hand.dof)))
    started = time.perf_counter()
    data = mujoco.MjData(scene.model)
    with Simulator(scene, config.backend, config.threads) as sim:
        for first in range(0, count, config.batch):
            batch = np.arange(first, min(first + config.batch, count))
            pre_pos = np.zeros((len(batch), 3))
            states, keep = [], []
            for row, g in enumerate(batch):
                pre = pregrasp(hand, palm_pos[g], palm_rot[g], q[g], config)
                pre_pos[row] = pre.palm_pos
                out["q_open"][g], out["q_ready"][g], out["q_target"][g] = pre.q_open, pre.q_ready, pre.q_target
                state = scene.initial_state(pre_pos[row], palm_rot[g], out["q_open"][g])
                if record is not None:
                    record(int(g), "pregrasp", state)
                contact = scene.contacts(state, data)
                out["pregrasp_depth"][g], out["pregrasp_self_overlap"][g] = contact["object_depth"], contact["self_depth"]
                if max(contact["object_depth"], contact["self_depth"]) > config.pregrasp_penetration:
                    out["outcome"][g] = PREGRASP_PENETRATION
                else:
                    states.append(state)
                    keep.append(row)
            keep = np.asarray(keep, int)
            grasps = batch[keep]
            if grasps.size:
                _validate_batch(sim, scene, config, grasps, pre_pos[keep], palm_pos, palm_rot, out, np.array(states),
                                tests, (n_approach, n_close, n_settle, n_lift, n_hold, n_push), force, lift_axis, record)
            if progress is not None:
                progress(int(batch[-1]) + 1)
        steps = sim.steps
        threads = sim.threads
    wall = time.perf_counter() - started
    timing = {"wall_s": wall, "grasps": count, "s_per_grasp": wall / max(count, 1),
              "grasps_per_s": count / wall if wall > 0 else float("nan"), "simulated_steps": int(steps),
              "steps_per_s": steps / wall if wall > 0 else float("nan"), "backend": config.backend,
              "threads": threads}
    return Validation(timing=timing, **out)


def _validate_batch(sim, scene, config, grasps, pre_pos, palm_pos, palm_rot, out, states, tests, steps, force, lift_axis,
                    record=None):
    """Steps 2-5 of the protocol for the grasps ``grasps`` (indices) that passed the pre-grasp check;
    ``record``: see :func:`validate_grasps`."""
    n_approach, n_close, n_settle, n_lift, n_hold, n_push = steps
    plan_pos, plan_rot = palm_pos[grasps], palm_rot[grasps]
    plan_quat = mat_to_quat(plan_rot)
    q_open, q_ready, q_target = out["q_open"][grasps], out["q_ready"][grasps], out["q_target"][grasps]
    reference_pos = np.einsum("bji,bj->bi", plan_rot, scene.object_com[None] - plan_pos)
    reference_rot = np.transpose(plan_rot, (0, 2, 1))

    def close_controls(rows, start, n):
        t = np.arange(start, start + n)
        move = _smoothstep((t + 1) / n_approach)[None, :, None]
        shut = _smoothstep((t + 1 - n_approach) / n_close)[None, :, None]
        palm = pre_pos[rows, None] + move * (plan_pos[rows] - pre_pos[rows])[:, None]
        # the fingers go from pre-grasp to ready as the palm moves in, then close onto the target
        targets = (q_open[rows, None] + move * (q_ready[rows] - q_open[rows])[:, None]
                   + shut * (q_target[rows] - q_ready[rows])[:, None])
        quat = np.broadcast_to(plan_quat[rows, None], (len(rows), n, 4))
        return scene.controls(targets, palm, quat, np.zeros((len(rows), n, 3)))

    closing = _Rollouts(states, np.zeros(len(grasps), bool), np.full(len(grasps), n_approach + n_close + n_settle),
                        reference_pos, reference_rot)

    def record_closing(rows):
        for row in rows:
            done = closing.done[row]
            phase = "approach" if done <= n_approach else ("close" if done <= n_approach + n_close else "settle")
            record(int(grasps[row]), phase, closing.states[row])

    _simulate(sim, scene, closing, close_controls, config, judge_drop=False,
              on_chunk=None if record is None else record_closing)
    _, _, object_pos, _ = scene.poses(closing.states)
    out["close_displacement"][grasps] = np.linalg.norm(object_pos - scene.object_com, axis=1)
    close_unstable = closing.outcome == UNSTABLE

    # branches from the closed grasp: [lift] + 6 pushes per grasp that closed stably
    branch_grasp, branch_kind = [], []  # kind: -1 lift, 0..5 push direction
    for row in np.flatnonzero(~close_unstable):
        if "lift" in tests:
            branch_grasp.append(row)
            branch_kind.append(-1)
        if "push" in tests:
            branch_grasp += [row] * 6
            branch_kind += list(range(6))
    branch_grasp, branch_kind = np.asarray(branch_grasp, int), np.asarray(branch_kind, int)
    if branch_grasp.size:
        is_lift = branch_kind == -1
        branches = _Rollouts(closing.states[branch_grasp], is_lift,
                             np.where(is_lift, n_lift + n_hold, n_push), reference_pos[branch_grasp],
                             reference_rot[branch_grasp])

        def branch_controls(rows, start, n):
            g = branch_grasp[rows]
            t = np.arange(start, start + n)
            up = _smoothstep((t + 1) / n_lift)[None, :, None] * is_lift[rows, None, None]
            palm = plan_pos[g, None] + config.lift_height * up * lift_axis
            targets = np.broadcast_to(q_target[g, None], (len(rows), n, q_target.shape[1]))
            quat = np.broadcast_to(plan_quat[g, None], (len(rows), n, 4))
            push = np.where(is_lift[rows, None], 0.0, force * PUSH_DIRECTIONS[np.maximum(branch_kind[rows], 0)])
            return scene.controls(targets, palm, quat, np.broadcast_to(push[:, None], (len(rows), n, 3)))

        def record_branches(rows):
            for row in rows:
                kind = branch_kind[row]
                phase = (("lift" if branches.done[row] <= n_lift else "hold") if kind == -1 else f"push {PUSH_NAMES[kind]}")
                record(int(grasps[branch_grasp[row]]), phase, branches.states[row])

        _simulate(sim, scene, branches, branch_controls, config, judge_drop=True,
                  on_chunk=None if record is None else record_branches)
        outcome, moved, turned = _judge(scene, branches, config)
        for k in range(len(branch_grasp)):
            g = grasps[branch_grasp[k]]
            if branch_kind[k] == -1:
                out["lift"][g], out["lift_displacement"][g], out["lift_rotation_deg"][g] = outcome[k], moved[k], turned[k]
            else:
                d = branch_kind[k]
                out["push"][g, d], out["push_displacement"][g, d], out["push_rotation_deg"][g, d] = outcome[k], moved[k], turned[k]
    for row, g in enumerate(grasps):
        if close_unstable[row]:
            out["lift"][g] = UNSTABLE if "lift" in tests else NOT_RUN
            out["push"][g] = UNSTABLE if "push" in tests else NOT_RUN
        out["outcome"][g] = _grasp_outcome(False, close_unstable[row], out["lift"][g], out["push"][g])


class Trajectory(NamedTuple):
    """One grasp's validation rollout (:func:`rollout_trajectory`), T recorded states: time (T,) s
    since pre-grasp, phase (T,) (names of PHASES), states (T, nstate) full physics states of the
    :class:`~planners.physics.Scene`, test ("lift" or a push direction of PUSH_NAMES), outcome (int
    index into OUTCOMES: of that test, or ``pregrasp_penetration`` / ``unstable``) and validation (the
    :class:`Validation` of this one grasp, G = 1)."""

    time: np.ndarray
    phase: tuple
    states: np.ndarray
    test: str
    outcome: int
    validation: Validation


def rollout_trajectory(scene: Scene, palm_pos, palm_rot, q, config: ValidationConfig = ValidationConfig(), *,
                       test: str = "lift", frame_s: float | None = None) -> Trajectory:
    """The states of ONE grasp's validation rollout (palm_pos (3,) m, palm_rot (3, 3), q (dof,) rad):
    pre-grasp, approach, close, settle, then test ``test`` ("lift": lift and hold; or one push
    direction, e.g. "+x"), recorded every ``check_s`` by :func:`validate_grasps` itself (the same
    scene, controls and checks; nothing is simulated twice). ``frame_s``: record every this long
    instead (it becomes ``check_s`` of this run: the solver's warm start restarts at each check, so
    the rollout can differ slightly from one checked every ``check_s``). States that are not finite
    (an unstable end) are left out."""
    names = ("lift",) + PUSH_NAMES
    if test not in names:
        raise ValidationError(f"test {test!r} unknown; tests: {', '.join(names)}")
    config = dataclasses.replace(config, tests="lift" if test == "lift" else "push", batch=1,
                                 check_s=config.check_s if frame_s is None else float(frame_s))
    config.validate("validation")
    keep = {"pregrasp", "approach", "close", "settle"} | ({"lift", "hold"} if test == "lift" else {f"push {test}"})
    recorded = []

    def record(grasp, phase, state):
        if phase in keep and np.all(np.isfinite(state)):
            recorded.append((phase, np.array(state, float)))

    validation = validate_grasps(scene, np.asarray(palm_pos, float)[None], np.asarray(palm_rot, float)[None],
                                 np.asarray(q, float)[None], config, record=record)
    states = np.array([state for _, state in recorded])
    if validation.outcome[0] in (PREGRASP_PENETRATION, UNSTABLE):
        outcome = int(validation.outcome[0])
    else:
        outcome = int(validation.lift[0] if test == "lift" else validation.push[0, PUSH_NAMES.index(test)])
    return Trajectory(time=scene.time(states) - scene.time(states[0]), phase=tuple(phase for phase, _ in recorded),
                      states=states, test=test, outcome=outcome, validation=validation)


# ------------------------------------------------------------------------- sweeps and their files

class SweepGrasps(NamedTuple):
    """A sweep directory read back: summary (results.json), arrays (grasps.npz, a dict), hand, the
    object's mesh (trimesh, metres; the GPIS zero level for point clouds), mesh_source ("mesh" or
    "gpis_zero_level") and the object's name."""

    summary: dict
    arrays: dict
    hand: object
    mesh: object
    mesh_source: str
    object_name: str


def _gpis_config(summary: dict):
    from gpis_jax.config import section_from_dict
    from gpis_jax.gpis import GPISConfig

    return section_from_dict(GPISConfig, dict(summary.get("config", {}).get("gpis", {})), "gpis")


def _object_mesh(summary: dict, arrays: dict, *, scale: float | None, zero_level_resolution: int, model=None):
    """(mesh, mesh_source, object name) of the object a sweep planned on, rebuilt from its
    ``results.json`` record (:func:`load_sweep`); ``model``: the GPIS it planned on, if at hand (for a
    point cloud; else refitted with the sweep's ``[gpis]`` config)."""
    from gpis_jax.objects import load_object

    record = summary.get("object", {})
    name, source = record.get("name", ""), record.get("source", "builtin")
    # the spec the sweep was given (a renamed built-in keeps its real spec); older files: name/source
    spec = record.get("spec") or (name if source == "builtin" else source)
    if scale is None:
        scale = record.get("scale")
    loaded = load_object(spec, scale=scale)
    if loaded.mesh is not None:
        mesh, mesh_source = loaded.mesh, "mesh"
    else:
        from gpis_jax.fidelity import zero_level_mesh
        from gpis_jax.pipeline import fit_object

        if model is None:
            model = fit_object(spec, _gpis_config(summary), scale=scale).model
        mesh, mesh_source = zero_level_mesh(model, resolution=zero_level_resolution), "gpis_zero_level"
    samples = arrays.get("surface_points")
    if samples is not None and len(samples) and loaded.mesh is not None:
        from gpis_jax.mesh_distance import MeshDistance

        distance = np.abs(MeshDistance(mesh, name=loaded.name)(np.asarray(samples, float)))
        if float(np.max(distance)) > 0.002:
            raise ValidationError(
                f"the object rebuilt from results.json ({spec}) is up to {1000 * float(np.max(distance)):.1f} mm away from "
                f"the sweep's surface samples: not the object that was planned on (a sweep run with --scale needs the "
                f"same --scale here)")
    return mesh, mesh_source, loaded.name


def load_sweep(sweep_dir, *, hand_spec: str | None = None, scale: float | None = None,
               zero_level_resolution: int = 48) -> SweepGrasps:
    """Read a sweep directory (``results.json`` + ``grasps.npz``) and rebuild its hand and object.

    The hand is ``hand_spec`` if given, else the built-in named in results.json (a sweep of a user
    spec needs ``hand_spec``); the object is the built-in or file recorded there, at ``scale``
    (results.json does not record ``--scale``: pass the sweep's). The rebuilt object must pass
    through the sweep's GPIS surface samples (within 2 mm) and the hand must have the recorded dof
    and fingers, else :class:`ValidationError`. Point clouds: the GPIS (refitted with the sweep's
    ``[gpis]`` config) zero-level mesh stands in for the mesh."""
    from hands.kinematics import load_hand

    folder = Path(sweep_dir)
    missing = [name for name in ("results.json", "grasps.npz") if not (folder / name).is_file()]
    if missing:
        raise ValidationError(f"--in {folder}: not a sweep directory (missing {', '.join(missing)}; "
                              "write one with gpis-grasp sweep --out DIR)")
    try:
        summary = json.loads((folder / "results.json").read_text())
        with np.load(folder / "grasps.npz") as stored:
            arrays = {key: stored[key] for key in stored.files}
    except (OSError, ValueError) as error:
        raise ValidationError(f"--in {folder}: cannot read the sweep files: {error}") from None
    for key in ("palm_pos", "palm_rot", "q", "feasible", "converged"):
        if key not in arrays:
            raise ValidationError(f"{folder / 'grasps.npz'}: no {key!r} array (written by an older gpis-grasp?)")
    recorded = summary.get("hand", {})
    try:
        hand = load_hand(hand_spec or recorded.get("name", ""))
    except GraspInputError as error:
        raise ValidationError(f"cannot load the sweep's hand ({error}); pass --hand SPEC.toml for a sweep of a "
                              "user hand spec") from None
    if hand.dof != recorded.get("dof", hand.dof) or list(hand.finger_names) != recorded.get("fingers", list(hand.finger_names)):
        raise ValidationError(f"hand {hand.name!r} ({hand.dof} dof, fingers {', '.join(hand.finger_names)}) does not match "
                              f"the sweep's ({recorded.get('dof')} dof, fingers {', '.join(recorded.get('fingers', []))})")
    if arrays["q"].shape[1:] != (hand.dof,):
        raise ValidationError(f"grasps.npz q has shape {arrays['q'].shape}, hand {hand.name!r} has {hand.dof} dof")
    mesh, mesh_source, object_name = _object_mesh(summary, arrays, scale=scale,
                                                  zero_level_resolution=zero_level_resolution)
    return SweepGrasps(summary, arrays, hand, mesh, mesh_source, object_name)


def recorded_protocol(sweep_dir, summary: dict | None = None) -> ValidationConfig:
    """The protocol that judged a sweep directory's grasps: the ``[validation]`` recorded in its
    ``validation.json``, else the one in its ``results.json`` config (``summary``), else the defaults."""
    from gpis_jax.config import section_from_dict

    path = Path(sweep_dir) / "validation.json"
    if path.is_file():
        try:
            recorded = json.loads(path.read_text())["config"]["validation"]
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise ValidationError(f"{path}: cannot read its [validation] config ({error!r}); validate again "
                                  "with --force") from None
    else:
        recorded = (summary or {}).get("config", {}).get("validation", {})
    return section_from_dict(ValidationConfig, dict(recorded), "validation")


def sweep_grasps(sweep, *, zero_level_resolution: int = 48) -> SweepGrasps:
    """An in-memory :class:`planners.sweep.Sweep` as :func:`load_sweep` would read it back from the
    files :func:`planners.sweep.write_sweep` writes (the same arrays, :func:`planners.result.result_arrays`),
    without writing them: its own hand, and its object rebuilt and checked as there (a point cloud's
    zero level from the GPIS it planned on)."""
    from .result import result_arrays

    arrays = result_arrays(sweep.result, sweep.grid, sweep.surface_points)
    mesh, mesh_source, object_name = _object_mesh(sweep.summary, arrays, scale=None, model=sweep.gpis,
                                                  zero_level_resolution=zero_level_resolution)
    return SweepGrasps(sweep.summary, arrays, sweep.hand, mesh, mesh_source, object_name)


def select_grasps(arrays: dict, which: str, limit: int | None = None) -> np.ndarray:
    """Indices (into the sweep's poses, ascending) of the grasps to validate: ``which`` of
    GRASP_SELECTIONS; with ``limit``, that many of them spread evenly over the pose order (every k-th,
    first and last included), so that a limited validation samples the whole grid of approach
    directions rather than its first rows (the grid is ordered by polar angle: the first poses all
    come from one side of the object)."""
    if which not in GRASP_SELECTIONS:
        raise ValidationError(f"grasps {which!r} unknown; choices: {', '.join(GRASP_SELECTIONS)}")
    feasible, converged = np.asarray(arrays["feasible"], bool), np.asarray(arrays["converged"], bool)
    mask = {"feasible": feasible, "converged": converged, "feasible_or_converged": feasible | converged,
            "all": np.ones_like(feasible)}[which]
    indices = np.flatnonzero(mask)
    if limit is not None:
        if limit < 0:
            raise ValidationError(f"--limit {limit}: must be >= 0")
        if limit < len(indices):
            indices = indices[np.unique(np.round(np.linspace(0, len(indices) - 1, limit)).astype(int))] if limit else indices[:0]
    return indices


class ValidationRun(NamedTuple):
    """What :func:`validate_sweep` produced: document (the ``validation.json`` dict) and arrays
    (the ``validation.npz`` dict)."""

    document: dict
    arrays: dict


def _rates(outcome: np.ndarray) -> dict:
    total = len(outcome)
    return {"count": int(total), **{f"{name}_rate": (float(np.mean(outcome == code)) if total else None)
                                    for code, name in enumerate(OUTCOMES)}}


def _test_rates(validation: Validation, rows: np.ndarray) -> dict:
    lift, push = validation.lift[rows], validation.push[rows]
    ran_lift, ran_push = lift != NOT_RUN, np.all(push != NOT_RUN, axis=1)
    return {
        "validated": int(len(rows)),
        "held": int(np.sum(validation.outcome[rows] == HELD)),
        "held_rate": float(np.mean(validation.outcome[rows] == HELD)) if len(rows) else None,
        "held_lift_rate": float(np.mean(lift == HELD)) if len(rows) and ran_lift.any() else None,
        "held_push_rate": float(np.mean(np.all(push == HELD, axis=1))) if len(rows) and ran_push.any() else None,
        "held_push_rate_per_direction": ({d: float(np.mean(push[:, k] == HELD)) for k, d in enumerate(PUSH_NAMES)}
                                         if len(rows) and ran_push.any() else None),
        "outcomes": {name: int(np.sum(validation.outcome[rows] == code)) for code, name in enumerate(OUTCOMES)},
    }


def validation_document(validation: Validation, indices: np.ndarray, arrays: dict, *, sweep_summary: dict,
                        scene: Scene, config: ValidationConfig, pieces_method: str, mesh_source: str,
                        wall_s_total: float) -> dict:
    """The ``validation.json`` schema: what was validated, rates per outcome (among all validated,
    among the feasible and among the converged ones), per test, the scene, the protocol, timing."""
    feasible = np.asarray(arrays["feasible"], bool)[indices]
    converged = np.asarray(arrays["converged"], bool)[indices]
    groups = {"validated": np.arange(len(indices)), "feasible": np.flatnonzero(feasible),
              "converged": np.flatnonzero(converged), "converged_not_feasible": np.flatnonzero(converged & ~feasible)}
    return {
        "hand": sweep_summary.get("hand"), "object": sweep_summary.get("object"), "method": sweep_summary.get("method"),
        "poses": int(len(arrays["q"])), "validated": int(len(indices)),
        "tests": list(config.test_names), "grasps": config.grasps,
        "rates": _rates(validation.outcome),
        "by_group": {name: _test_rates(validation, rows) for name, rows in groups.items()},
        "sweep_feasible": int(np.sum(arrays["feasible"])), "sweep_converged": int(np.sum(arrays["converged"])),
        "close_displacement_median_m": (float(np.nanmedian(validation.close_displacement))
                                        if np.isfinite(validation.close_displacement).any() else None),
        "scene": {**scene.info, "collision_geometry": pieces_method, "mesh_source": mesh_source},
        "protocol": {"outcomes": list(OUTCOMES), "push_directions": list(PUSH_NAMES),
                     "push_force_n": config.push_force_per_kg * scene.object_mass},
        "timing": {**validation.timing, "wall_s_total": wall_s_total},
        "device": f"cpu ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)",
        "mujoco": mujoco.__version__,
        "config": {"validation": dataclasses.asdict(config)},
    }


def validation_arrays(validation: Validation, indices: np.ndarray, arrays: dict) -> dict:
    """The ``validation.npz`` schema: per validated grasp its pose index into grasps.npz, the
    :class:`Validation` fields, its sweep levels (feasible, converged), and the code tables."""
    out = {"index": np.asarray(indices, np.int64)}
    out.update({name: np.asarray(value) for name, value in validation._asdict().items() if name != "timing"})
    out.update(feasible=np.asarray(arrays["feasible"], bool)[indices],
               converged=np.asarray(arrays["converged"], bool)[indices],
               outcome_names=np.array(OUTCOMES), push_directions=PUSH_DIRECTIONS, push_names=np.array(PUSH_NAMES))
    return out


def validate_sweep(sweep_dir, config: ValidationConfig = ValidationConfig(), *, limit: int | None = None,
                   hand_spec: str | None = None, scale: float | None = None, progress: bool = False) -> ValidationRun:
    """Validate a sweep directory's grasps (``config.grasps``, at most ``limit``): read it
    (:func:`load_sweep`), then :func:`validate_sweep_grasps`; returns the documents, writes nothing."""
    started = time.perf_counter()
    sweep = load_sweep(sweep_dir, hand_spec=hand_spec, scale=scale, zero_level_resolution=config.zero_level_resolution)
    return validate_sweep_grasps(sweep, config, limit=limit, progress=progress, started=started)


def validate_sweep_grasps(sweep: SweepGrasps, config: ValidationConfig = ValidationConfig(), *,
                          limit: int | None = None, progress: bool = False, started: float | None = None) -> ValidationRun:
    """Validate the grasps of a sweep read back (:func:`load_sweep`) or held in memory
    (:func:`sweep_grasps`): select ``config.grasps`` (at most ``limit``), build the scene, run
    :func:`validate_grasps`; returns the documents, writes nothing. ``started``: the
    ``time.perf_counter()`` that ``wall_s_total`` counts from (default: now)."""
    started = time.perf_counter() if started is None else started
    indices = select_grasps(sweep.arrays, config.grasps, limit)
    scene, pieces = sweep_scene(sweep, config)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(indices), desc=f"validate {sweep.hand.name} x {sweep.object_name}", unit="grasp")

    def report(done):
        if bar is not None:
            bar.n = done
            bar.refresh()

    arrays = sweep.arrays
    validation = validate_grasps(scene, arrays["palm_pos"][indices], arrays["palm_rot"][indices], arrays["q"][indices],
                                 config, progress=report)
    if bar is not None:
        bar.close()
    document = validation_document(validation, indices, arrays, sweep_summary=sweep.summary, scene=scene, config=config,
                                   pieces_method=pieces.method, mesh_source=sweep.mesh_source,
                                   wall_s_total=time.perf_counter() - started)
    return ValidationRun(document, validation_arrays(validation, indices, arrays))


def sweep_scene(sweep: SweepGrasps, config: ValidationConfig = ValidationConfig()):
    """(the validation :class:`~planners.physics.Scene` of a sweep's hand and object, the object's
    convex pieces (:func:`planners.convex.convex_pieces`, with their ``method``))."""
    from .convex import convex_pieces
    from .physics import build_scene

    pieces = convex_pieces(sweep.mesh, convex_tolerance=config.convex_tolerance, coacd_threshold=config.coacd_threshold,
                           coacd_max_hulls=config.coacd_max_hulls, coacd_seed=config.coacd_seed)
    return build_scene(sweep.hand, pieces.pieces, sweep.mesh, config), pieces


def write_validation(run: ValidationRun, sweep_dir, force: bool = False) -> list[Path]:
    """Write ``validation.json`` and ``validation.npz`` into the sweep directory, atomically;
    refuses to overwrite an existing result unless ``force``."""
    out = files.check_writable(sweep_dir, VALIDATION_FILES, force)
    return files.write_all(out, {"validation.json": files.json_bytes(run.document),
                                 "validation.npz": files.npz_bytes(run.arrays)})
