"""The MJX back end of the validation rollouts (planners/mjx_rollout.py) against MuJoCo C."""

import numpy as np

from hands.kinematics import load_hand
from planners.mjx_rollout import _bucket
from planners.physics import Simulator, build_scene, mat_to_quat


def test_bucket_reuses_a_compiled_batch_size():
    assert _bucket(5) == 8 and _bucket(9) == 16 and _bucket(300) == 512
    assert _bucket(100, {512}) == 512 and _bucket(600, {512}) == 1024 and _bucket(20, {16, 64}) == 64


def test_mjx_rollout_follows_mujoco_c():
    """Two rollouts of the hand alone (no object), the fingers driven open toward other targets for
    40 steps (80 ms; opening, so that no link touches another: MJX's collision routines are not C's),
    the second with gravity: MJX ends where MuJoCo C's rollout ends (joint angles to 2 mrad, the palm
    to 0.1 mm; MJX runs in float32 here) and keeps the batch's order."""
    hand = load_hand("dora")
    scene = build_scene(hand)
    rot = np.eye(3)
    q0 = np.zeros((2, hand.dof))
    q1 = -np.tile(np.linspace(0.05, 0.3, hand.dof), (2, 1))
    q1[1] *= 0.5
    palm = np.array([[0.0, 0.0, 0.2], [0.05, 0.0, 0.2]])
    states = np.stack([scene.initial_state(palm[b], rot, q0[b]) for b in range(2)])
    steps = 40
    controls = scene.controls(np.repeat(q1[:, None], steps, axis=1), np.repeat(palm[:, None], steps, axis=1),
                              np.broadcast_to(mat_to_quat(rot[None])[:, None], (2, steps, 4)), np.zeros((2, steps, 3)))
    flags = np.array([False, True])
    with Simulator(scene, "rollout", threads=1) as sim:
        reference = sim.run(flags, states, controls)
    with Simulator(scene, "mjx") as sim:
        final = sim.run(flags, states, controls)
    assert np.all(np.isfinite(final))
    np.testing.assert_allclose(final[:, 0], reference[:, 0], atol=1e-6)  # time
    qpos, qpos_ref = scene.qpos(final), scene.qpos(reference)
    np.testing.assert_allclose(qpos[:, scene.hand_qpos], qpos_ref[:, scene.hand_qpos], atol=2e-3)
    np.testing.assert_allclose(qpos[:, scene.palm_qpos[:3]], qpos_ref[:, scene.palm_qpos[:3]], atol=1e-4)
    moved = np.abs(qpos_ref[:, scene.hand_qpos] - q0).min(axis=1)
    assert np.all(moved > 0.01)  # the fingers did move: the comparison is not of two resting hands
