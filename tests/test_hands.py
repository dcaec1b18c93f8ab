"""Hands: spec validation, MJX kinematics vs MuJoCo C, the hand Jacobian (Eq. 49-50), link points, render.

MJX compiles slowly (seconds per function), so each built-in hand compiles ONE batched function of
all the kinematics outputs (module fixture) and the tests check its outputs; single-call and
float32 checks compile once more, for one hand each.
"""

from __future__ import annotations

import re
import shutil

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from gpis_jax.errors import HandSpecError, OptionError
from gpis_jax.safe_math import skew
from hands.kinematics import (
    builtin_hands, describe_hand, fingertip_frames, forward, hand_jacobian, link_points, load_hand,
)
from hands.se3 import integrate_palm_pose, so3_exp
from hands.spec import ASSETS_DIR, read_spec

BATCH = 400
EXPECTED = {"dora": (3, 8), "allegro": (4, 16), "leap": (4, 16)}


def _random_rotations(rng, count):
    quat = rng.normal(size=(count, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    mats = np.zeros((count, 9))
    for i in range(count):
        mujoco.mju_quat2Mat(mats[i], quat[i])
    return mats.reshape(count, 3, 3)


def _stencil(hand, palm_pos, palm_rot, q, step):
    """Central-difference stencil in U = [palm twist (6), qdot (dof)] around one configuration."""
    size = 6 + hand.dof
    poses, rots, qs = [], [], []
    for k in range(size):
        for sign in (1.0, -1.0):
            u = np.zeros(size)
            u[k] = sign * step
            p, r = integrate_palm_pose(jnp.asarray(palm_pos), jnp.asarray(palm_rot), jnp.asarray(u[:6]))
            poses.append(np.asarray(p))
            rots.append(np.asarray(r))
            qs.append(q + u[6:])
    return np.array(poses), np.array(rots), np.array(qs)


def _everything(hand):
    def one(palm_pos, palm_rot, q):
        tip_pos, tip_normal = fingertip_frames(hand, palm_pos, palm_rot, q)
        data = forward(hand, q)
        return {
            "tip_pos": tip_pos, "tip_normal": tip_normal,
            "jac": hand_jacobian(hand, palm_pos, palm_rot, q),
            "jac_geometric": hand_jacobian(hand, palm_pos, palm_rot, q, method="geometric"),
            "links": link_points(hand, palm_pos, palm_rot, q),
            "xpos": data.xpos, "xmat": data.xmat, "site_xmat": data.site_xmat,
        }
    return jax.jit(jax.vmap(one))


@pytest.fixture(scope="module")
def hands():
    return {name: load_hand(name) for name in builtin_hands()}


@pytest.fixture(scope="module")
def batches(hands):
    """Per hand: BATCH random configurations (the last rows: a finite-difference stencil around
    row 0) and the outputs of one jitted, vmapped evaluation of every kinematics function."""
    rng = np.random.default_rng(7)
    out = {}
    for name, hand in hands.items():
        lower, upper = np.asarray(hand.q_lower), np.asarray(hand.q_upper)
        q = rng.uniform(lower + 0.05, upper - 0.05, size=(BATCH, hand.dof))
        palm_pos = rng.uniform(-0.3, 0.3, size=(BATCH, 3))
        palm_rot = _random_rotations(rng, BATCH)
        fd_pos, fd_rot, fd_q = _stencil(hand, palm_pos[0], palm_rot[0], q[0], 1e-6)
        count = len(fd_q)
        palm_pos[-count:], palm_rot[-count:], q[-count:] = fd_pos, fd_rot, fd_q
        result = _everything(hand)(jnp.asarray(palm_pos), jnp.asarray(palm_rot), jnp.asarray(q))
        out[name] = dict(palm_pos=palm_pos, palm_rot=palm_rot, q=q, fd_count=count,
                         **jax.tree_util.tree_map(np.asarray, result))
    return out


def _c_kinematics(hand, q):
    model = hand.mj_model
    data = mujoco.MjData(model)
    data.qpos[np.asarray(hand.qpos_adr)] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    return model, data


# ------------------------------------------------------------------------------------- loading

@pytest.mark.parametrize("name", list(EXPECTED))
def test_builtin_hand_loads_with_q_star_inside_limits(hands, name):
    hand = hands[name]
    fingers, dof = EXPECTED[name]
    assert builtin_hands() == ("dora", "allegro", "leap")
    assert (hand.n_fingers, hand.dof) == (fingers, dof)
    assert sum(hand.finger_dof) == dof == hand.mj_model.nq == hand.q_star.shape[0]
    assert np.all(np.asarray(hand.q_lower) < np.asarray(hand.q_upper))
    assert np.all(np.asarray(hand.q_star) > np.asarray(hand.q_lower))
    assert np.all(np.asarray(hand.q_star) < np.asarray(hand.q_upper))
    assert np.allclose(np.linalg.norm(np.asarray(hand.tip_normal_axes), axis=1), 1.0)
    assert abs(float(jnp.dot(hand.approach_axis, hand.up_axis))) < 1e-9
    # every actuator is a position servo on one joint, ctrlrange = joint range
    model = hand.mj_model
    assert model.nu == dof and np.all(model.actuator_gainprm[:, 0] > 0)
    assert np.allclose(model.actuator_ctrlrange, model.jnt_range[model.actuator_trnid[:, 0]])
    assert np.all((model.geom_contype | model.geom_conaffinity)[model.geom_bodyid > 0] > 0)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_describe_hand_reports_reach_and_limits(hands, name):
    hand = hands[name]
    info = describe_hand(hand, num_samples=256)
    assert info["name"] == name and info["dof"] == hand.dof
    assert [f["name"] for f in info["fingers"]] == list(hand.finger_names)
    joints = [j for f in info["fingers"] for j in f["joints"]]
    assert [j["name"] for j in joints] == list(hand.joint_names)
    assert all(j["lower"] < j["q_star"] < j["upper"] for j in joints)
    _, data = _c_kinematics(hand, np.asarray(hand.q_star))
    for finger, tip in zip(info["fingers"], data.site_xpos[np.asarray(hand.tip_site_ids)]):
        # reach covers q* and is of hand size; the q* tip lies in front of the palm
        assert np.linalg.norm(tip) - 1e-9 <= finger["reach_m"] < 0.35
        assert finger["tip_along_approach_at_q_star_m"] == pytest.approx(float(tip @ np.asarray(hand.approach_axis)))
        assert finger["tip_along_approach_at_q_star_m"] > 0.05


@pytest.mark.parametrize("name", list(EXPECTED))
def test_fingertip_normals_at_q_star_face_the_grasp(hands, name):
    """At q* every fingertip normal points toward the centroid of the fingertips (so the pads face
    each other around an object there) and that centroid lies in front of the palm."""
    hand = hands[name]
    _, data = _c_kinematics(hand, np.asarray(hand.q_star))
    sites = np.asarray(hand.tip_site_ids)
    tip_pos = data.site_xpos[sites]
    tip_normal = np.einsum("nij,nj->ni", data.site_xmat[sites].reshape(-1, 3, 3), np.asarray(hand.tip_normal_axes))
    centroid = tip_pos.mean(0)
    toward = centroid - tip_pos
    toward /= np.linalg.norm(toward, axis=1, keepdims=True)
    assert np.all(np.sum(tip_normal * toward, axis=1) > 0.15), np.sum(tip_normal * toward, axis=1)
    assert centroid @ np.asarray(hand.approach_axis) > 0.05


@pytest.mark.parametrize("name", list(EXPECTED))
def test_physics_servos_hold_q_star(hands, name):
    """The position actuators (C MuJoCo, gravity on, palm fixed) settle near q* from q = 0."""
    hand = hands[name]
    model = hand.mj_model
    data = mujoco.MjData(model)
    target = np.zeros(model.nq)
    target[np.asarray(hand.qpos_adr)] = np.asarray(hand.q_star)
    data.ctrl[:] = target[model.jnt_qposadr[model.actuator_trnid[:, 0]]]
    for _ in range(500):
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))
    assert np.max(np.abs(data.qpos - target)) < 0.05


# ------------------------------------------------------------------------- kinematics vs MuJoCo C

@pytest.mark.parametrize("name", list(EXPECTED))
def test_mjx_kinematics_match_mujoco_c(hands, batches, name):
    hand, batch = hands[name], batches[name]
    sites = np.asarray(hand.tip_site_ids)
    axes = np.asarray(hand.tip_normal_axes)
    body = np.asarray(hand.link_point_body)
    offsets = np.asarray(hand.link_point_offsets)
    for b in range(0, BATCH, 20):
        model, data = _c_kinematics(hand, batch["q"][b])
        pos, rot = batch["palm_pos"][b], batch["palm_rot"][b]
        np.testing.assert_allclose(batch["xpos"][b], data.xpos, atol=1e-9)
        np.testing.assert_allclose(batch["xmat"][b].reshape(-1, 9), data.xmat, atol=1e-9)
        np.testing.assert_allclose(batch["site_xmat"][b].reshape(-1, 9), data.site_xmat, atol=1e-9)
        np.testing.assert_allclose(batch["tip_pos"][b], pos + data.site_xpos[sites] @ rot.T, atol=1e-9)
        site_rot = data.site_xmat[sites].reshape(-1, 3, 3)
        np.testing.assert_allclose(batch["tip_normal"][b], np.einsum("ij,njk,nk->ni", rot, site_rot, axes), atol=1e-9)
        points = data.xpos[body] + np.einsum("pij,pj->pi", data.xmat[body].reshape(-1, 3, 3), offsets)
        np.testing.assert_allclose(batch["links"][b], pos + points @ rot.T, atol=1e-9)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_jacobian_matches_mj_jac_site_and_eq50(hands, batches, name):
    """Finger blocks equal ``mj_jacSite`` (rotated to the world); palm blocks are Eq. 50; zero elsewhere."""
    hand, batch = hands[name], batches[name]
    dof_adr = hand.mj_model.jnt_dofadr[[mujoco.mj_name2id(hand.mj_model, mujoco.mjtObj.mjOBJ_JOINT, j)
                                         for j in hand.joint_names]]
    mask = hand.finger_joint_mask
    for b in range(0, BATCH, 40):
        model, data = _c_kinematics(hand, batch["q"][b])
        rot = batch["palm_rot"][b]
        jac = batch["jac"][b]
        assert jac.shape == (6 * hand.n_fingers, 6 + hand.dof)
        for i, site in enumerate(hand.tip_site_ids):
            jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, data, jacp, jacr, site)
            rows = jac[6 * i:6 * i + 6]
            np.testing.assert_allclose(rows[:3, 6:], rot @ jacp[:, dof_adr], atol=1e-9)
            np.testing.assert_allclose(rows[3:, 6:], rot @ jacr[:, dof_adr], atol=1e-9)
            lever = rot @ data.site_xpos[site]  # palm origin -> tip, world frame (Eq. 50)
            np.testing.assert_array_equal(rows[:3, :3], np.eye(3))
            np.testing.assert_allclose(rows[:3, 3:6], -np.asarray(skew(jnp.asarray(lever))), atol=1e-12)
            np.testing.assert_array_equal(rows[3:, :3], np.zeros((3, 3)))
            np.testing.assert_array_equal(rows[3:, 3:6], np.eye(3))
            # Eq. 49: finger i's rows vanish exactly on the other fingers' joints, not on its own
            np.testing.assert_array_equal(rows[:, 6:][:, ~mask[i]], 0.0)
            assert np.all(np.linalg.norm(rows[:, 6:][:, mask[i]], axis=0) > 1e-3)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_geometric_jacobian_equals_the_autodiff_one(hands, batches, name):
    batch = batches[name]
    np.testing.assert_allclose(batch["jac_geometric"], batch["jac"], atol=1e-12)
    with pytest.raises(OptionError, match="methods: autodiff, geometric"):
        hand_jacobian(hands[name], jnp.zeros(3), jnp.eye(3), hands[name].q_star, method="numeric")


@pytest.mark.parametrize("name", list(EXPECTED))
def test_jacobian_matches_central_differences(hands, batches, name):
    """J_k columns = central differences of tip positions and frame rotations when the palm pose is
    moved by ``integrate_palm_pose`` and q by ``qdot`` (step 1e-6, float64)."""
    hand, batch = hands[name], batches[name]
    count = batch["fd_count"]
    step = 1e-6
    pos = batch["tip_pos"][-count:]  # (2 * (6 + dof), n, 3), +h then -h per column
    rot = np.einsum("bij,bnjk->bnik", batch["palm_rot"][-count:],
                    batch["site_xmat"][-count:][:, np.asarray(hand.tip_site_ids)])
    rot0 = np.einsum("ij,njk->nik", batch["palm_rot"][0], batch["site_xmat"][0][np.asarray(hand.tip_site_ids)])
    linear = (pos[0::2] - pos[1::2]) / (2 * step)  # (6 + dof, n, 3)
    drot = (rot[0::2] - rot[1::2]) / (2 * step)
    spin = np.einsum("knij,nlj->knil", drot, rot0)
    angular = np.stack([spin[..., 2, 1], spin[..., 0, 2], spin[..., 1, 0]], -1)
    jac = batch["jac"][0].reshape(hand.n_fingers, 6, 6 + hand.dof)
    np.testing.assert_allclose(jac[:, :3, :], np.transpose(linear, (1, 2, 0)), atol=2e-7)
    np.testing.assert_allclose(jac[:, 3:, :], np.transpose(angular, (1, 2, 0)), atol=2e-7)


def test_single_jitted_calls_equal_the_vmapped_batch_and_palm_twist_autodiff(hands, batches):
    """A loop of jitted single-configuration calls reproduces rows of the vmapped batch, and J_k
    equals jax.jacfwd of fingertip_frames composed with integrate_palm_pose at zero twist."""
    hand, batch = hands["dora"], batches["dora"]

    def single(palm_pos, palm_rot, q):
        def moved(u):
            pos, rot = integrate_palm_pose(palm_pos, palm_rot, u[:6])
            return fingertip_frames(hand, pos, rot, q + u[6:])

        d_pos, d_normal = jax.jacfwd(moved)(jnp.zeros(6 + q.shape[0], q.dtype))
        frames = fingertip_frames(hand, palm_pos, palm_rot, q)
        return frames, hand_jacobian(hand, palm_pos, palm_rot, q), d_pos, d_normal

    single = jax.jit(single)
    for b in (0, 123, 299):
        (tip_pos, tip_normal), jac, d_pos, d_normal = jax.tree_util.tree_map(
            np.asarray, single(*(jnp.asarray(batch[k][b]) for k in ("palm_pos", "palm_rot", "q"))))
        np.testing.assert_allclose(tip_pos, batch["tip_pos"][b], atol=1e-12)
        np.testing.assert_allclose(tip_normal, batch["tip_normal"][b], atol=1e-12)
        np.testing.assert_allclose(jac, batch["jac"][b], atol=1e-12)
        jac = jac.reshape(hand.n_fingers, 6, -1)
        np.testing.assert_allclose(jac[:, :3], d_pos, atol=1e-10)  # linear rows = d tip_pos / dU
        # d n / dU = w x n = -[n]x J_w (angular rows seen through the normal)
        expected = -np.einsum("nij,njk->nik", np.asarray(skew(jnp.asarray(tip_normal))), jac[:, 3:])
        np.testing.assert_allclose(d_normal, expected, atol=1e-10)


def test_float32_inputs_give_float32_results_close_to_float64(hands, batches):
    hand, batch = hands["allegro"], batches["allegro"]
    fn = jax.jit(lambda p, r, q: (fingertip_frames(hand, p, r, q), hand_jacobian(hand, p, r, q),
                                  hand_jacobian(hand, p, r, q, method="geometric"), link_points(hand, p, r, q)))
    b = 5
    (tip_pos, tip_normal), jac, jac_geometric, links = fn(
        *(jnp.asarray(batch[k][b], jnp.float32) for k in ("palm_pos", "palm_rot", "q")))
    for value in (tip_pos, tip_normal, jac, jac_geometric, links):
        assert value.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(tip_pos), batch["tip_pos"][b], atol=2e-5)
    np.testing.assert_allclose(np.asarray(tip_normal), batch["tip_normal"][b], atol=2e-5)
    np.testing.assert_allclose(np.asarray(jac), batch["jac"][b], atol=2e-5)
    np.testing.assert_allclose(np.asarray(jac_geometric), batch["jac"][b], atol=2e-5)
    np.testing.assert_allclose(np.asarray(links), batch["links"][b], atol=2e-5)


# -------------------------------------------------------------------------------- link points

def _surface_distance(model, geom, local):
    kind, size = model.geom_type[geom], model.geom_size[geom]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return np.max(np.abs(local) / size, axis=1) - 1.0  # 0 on the surface (relative)
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        axial = np.clip(local[:, 2], -size[1], size[1])
        return (np.linalg.norm(local - np.outer(axial, [0, 0, 1]), axis=1) - size[0]) / size[0]
    raise AssertionError(f"unexpected geom type {kind}")


@pytest.mark.parametrize("name", list(EXPECTED))
def test_link_points_cover_every_link_geom_on_its_surface(hands, name):
    hand = hands[name]
    model = hand.mj_model
    body = np.asarray(hand.link_point_body)
    offsets = np.asarray(hand.link_point_offsets)
    assert offsets.shape == (len(body), 3) and len(hand.link_point_is_tip) == len(body)
    assert set(body) == set(model.geom_bodyid[model.geom_bodyid > 0])
    on_some_geom = np.zeros(len(body), bool)
    for geom in np.flatnonzero(model.geom_bodyid > 0):
        mine = body == model.geom_bodyid[geom]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[geom])
        local = (offsets - model.geom_pos[geom]) @ rot.reshape(3, 3)
        on_this = mine & (np.abs(_surface_distance(model, geom, local)) < 1e-9)
        assert 8 <= on_this.sum() <= 64  # a few dozen points per geom
        on_some_geom |= on_this
    assert np.all(on_some_geom)
    # tip points are exactly the points on the fingertip bodies
    tip_bodies = set(hand.tip_body_ids)
    assert np.array_equal(np.asarray(hand.link_point_is_tip), np.isin(body, list(tip_bodies)))
    finger = np.asarray(hand.link_point_finger)
    for i, tip_body in enumerate(hand.tip_body_ids):
        assert np.all(finger[body == tip_body] == i)
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "palm")
    assert np.any(body == palm) and np.all(finger[body == palm] == -1)


# ----------------------------------------------------------------------------------- bad specs

def _copy_dora(tmp_path):
    shutil.copy(ASSETS_DIR / "dora.xml", tmp_path / "dora.xml")
    return (ASSETS_DIR / "dora.toml").read_text()


def _write(tmp_path, text, name="hand.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


BAD_SPECS = [
    ("missing site", lambda t: t.replace('tip_site = "left_tip"', 'tip_site = "left_tipp"'),
     r"site 'left_tipp' not in model; sites: left_tip, right_tip, middle_tip"),
    ("missing joint", lambda t: t.replace('"finger_right_front_joint"]', '"finger_right_nail_joint"]'),
     r"joint 'finger_right_nail_joint' not in model; joints: finger_left_back_joint"),
    ("finger without joints",
     lambda t: t.replace('joints = ["finger_middle_middle_joint", "finger_middle_front_joint"]', "joints = []"),
     r"finger 'middle'.*has no joints"),
    ("q* outside limits", lambda t: t.replace("q_star = [0.0, 0.4]", "q_star = [0.0, 2.0]"),
     r"q_star 2.0 for joint 'finger_middle_front_joint' is outside its limits \[-0.1745, 1.5708\]"),
    ("q* wrong length", lambda t: t.replace("q_star = [0.0, 0.4]", "q_star = [0.0]"),
     r"q_star has 1 value\(s\) but the finger has 2 joint\(s\)"),
    ("unknown top key", lambda t: t.replace('palm_body = "palm"', 'palm_body = "palm"\npalm_colour = "red"'),
     r"unknown key\(s\) 'palm_colour'; valid keys: name, description, mjcf"),
    ("unknown finger key", lambda t: t.replace('tip_site = "middle_tip"', 'tip_site = "middle_tip"\nstiffness = 3'),
     r"finger 'middle': unknown key\(s\) 'stiffness'; valid keys: name, joints, tip_site"),
    ("missing mjcf file", lambda t: t.replace('mjcf = "dora.xml"', 'mjcf = "nowhere.xml"'),
     r"mjcf file .*nowhere.xml not found"),
    ("missing palm body", lambda t: t.replace('palm_body = "palm"', 'palm_body = "hand"'),
     r"palm_body 'hand' not in model; bodies: palm, finger_left_back_link"),
    ("palm body not the root", lambda t: t.replace('palm_body = "palm"', 'palm_body = "finger_left_back_link"'),
     r"single root body.*root bodies: palm"),
    ("joint used twice",
     lambda t: t.replace('joints = ["finger_middle_middle_joint", "finger_middle_front_joint"]',
                         'joints = ["finger_middle_middle_joint", "finger_left_front_joint"]'),
     r"joint 'finger_left_front_joint' is already used by finger 'left'"),
    ("joint not on the finger's chain",
     lambda t: t.replace('joints = ["finger_middle_middle_joint", "finger_middle_front_joint"]',
                         'joints = ["finger_middle_middle_joint"]').replace("q_star = [0.0, 0.4]", "q_star = [0.0]"),
     r"not the joints on the chain.*chain joints: finger_middle_middle_joint, finger_middle_front_joint"),
    ("joints out of order",
     lambda t: t.replace('joints = ["finger_middle_middle_joint", "finger_middle_front_joint"]',
                         'joints = ["finger_middle_front_joint", "finger_middle_middle_joint"]'),
     r"list the joints from the palm to the tip"),
    ("zero axis", lambda t: t.replace("approach_axis = [1.0, 0.0, 0.0]", "approach_axis = [0.0, 0.0, 0.0]"),
     r"approach_axis = \[0.0, 0.0, 0.0\] is the zero vector"),
    ("axes not orthogonal", lambda t: t.replace("up_axis = [0.0, 0.0, 1.0]", "up_axis = [1.0, 0.0, 1.0]"),
     r"not orthogonal"),
    ("axis of two components", lambda t: t.replace("up_axis = [0.0, 0.0, 1.0]", "up_axis = [0.0, 1.0]"),
     r"up_axis must have 3 components"),
    ("not TOML", lambda t: t + "\n[[finger\n", r"not valid TOML"),
]


@pytest.mark.parametrize("label,edit,message", BAD_SPECS, ids=[b[0] for b in BAD_SPECS])
def test_bad_spec_raises_hand_spec_error_with_a_helpful_message(tmp_path, label, edit, message):
    path = _write(tmp_path, edit(_copy_dora(tmp_path)))
    with pytest.raises(HandSpecError, match=message):
        load_hand(path)


def _edit_mjcf(tmp_path, old, new):
    text = (ASSETS_DIR / "dora.xml").read_text()
    assert old in text
    (tmp_path / "dora.xml").write_text(text.replace(old, new, 1))
    return _write(tmp_path, (ASSETS_DIR / "dora.toml").read_text())


def test_bad_mjcf_raises_hand_spec_error(tmp_path):
    palm = '<body name="palm" childclass="dora">'
    path = _edit_mjcf(tmp_path, palm, palm.replace(">", ' pos="0 0 0.1">'))
    with pytest.raises(HandSpecError, match="must sit at the origin with identity orientation"):
        load_hand(path)
    path = _edit_mjcf(tmp_path, palm, palm + "\n<freejoint/>")
    with pytest.raises(HandSpecError, match="has a joint; the palm must be fixed"):
        load_hand(path)
    path = _edit_mjcf(tmp_path, '<geom name="palm" ', '<body name="wrist_camera"><joint name="extra" class="rotation"/>'
                      '<geom size="0.01 0.01 0.01" pos="-0.02 0 0" mass="0.01"/></body>\n<geom name="palm" ')
    with pytest.raises(HandSpecError, match=r"MJCF joint\(s\) extra belong to no finger"):
        load_hand(path)
    path = _edit_mjcf(tmp_path, '<joint name="finger_middle_front_joint" class="distal" axis="0 0 1"/>',
                      '<joint name="finger_middle_front_joint" class="distal" axis="0 0 1" limited="false"/>')
    with pytest.raises(HandSpecError, match="'finger_middle_front_joint' has no range"):
        load_hand(path)
    path = _edit_mjcf(tmp_path, "<mujoco model", "<mujoco <model")
    with pytest.raises(HandSpecError, match="MuJoCo cannot load"):
        load_hand(path)
    with pytest.raises(HandSpecError, match="built-in hands: dora, allegro, leap"):
        load_hand("shadow")


def test_non_unit_axes_are_normalised(tmp_path):
    text = _copy_dora(tmp_path).replace("approach_axis = [1.0, 0.0, 0.0]", "approach_axis = [2.0, 0.0, 0.0]")
    text = text.replace("tip_normal_axis = [0.0, 0.0, 1.0]  # the site", "tip_normal_axis = [0, 0, 5.0]  # the site")
    spec = read_spec(_write(tmp_path, text))
    assert spec.approach_axis == (1.0, 0.0, 0.0)
    assert spec.fingers[0].tip_normal_axis == (0.0, 0.0, 1.0)
    assert re.fullmatch(r".*hand\.toml", str(spec.spec_path))


# --------------------------------------------------------------------------------------- render

def test_render_matplotlib_fallback_writes_a_png(hands, tmp_path):
    from hands.render import render_hand

    hand = hands["allegro"]
    out = tmp_path / "figs" / "allegro.png"
    palm_rot = np.asarray(so3_exp(jnp.array([0.0, 0.3, 0.0])))
    backend = render_hand(hand, out, palm_pos=np.array([0.1, 0.0, 0.2]), palm_rot=palm_rot,
                          extra_geoms=[{"type": "sphere", "pos": [0.18, 0.0, 0.22], "radius": 0.03},
                                       {"type": "points", "points": np.zeros((5, 3))}],
                          backend="matplotlib", width=320, height=240)
    assert backend == "matplotlib"
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000
    with pytest.raises(OptionError, match="type 'cone' unknown"):
        render_hand(hand, out, extra_geoms=[{"type": "cone"}], backend="matplotlib")
