"""Physics validation (issue 10): the scene is stable, the protocol tells a firm grasp from a lost one
and from a penetrating one, the same inputs give the same outcomes, and the commands write their files.

A box between the DoraHand's fingers: at q = 0 the three pads stand 62 mm apart facing each other
along y (two on one side, one opposing), so a 61 mm wide box touches all three pads. Durations are
the defaults (a grasp costs about 8,000 simulation steps, ~0.1 s on 2 cores).
"""

import json

import matplotlib.image
import numpy as np
import pytest
import trimesh

from gpis_jax.errors import ValidationError
from hands.kinematics import load_hand
from planners.config import ValidationConfig
from planners.convex import convex_pieces
from planners.physics import build_scene, hold_still
from planners.validate import (DROPPED, HELD, NOT_RUN, OUTCOMES, PREGRASP_PENETRATION, pregrasp, rollout_trajectory,
                               select_grasps, validate_grasps)

BOX_CENTRE = np.array([0.215, 0.0, 0.0])  # between the pads, 10 cm in front of the palm face


def _box(extents, centre):
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(centre)
    return box


@pytest.fixture(scope="module")
def dora():
    return load_hand("dora")


@pytest.fixture(scope="module")
def box_scene(dora):
    box = _box((0.04, 0.061, 0.12), BOX_CENTRE)
    return build_scene(dora, convex_pieces(box).pieces, box)


def _grasps(*palm_positions, dof=8):
    palm_pos = np.array(palm_positions, float)
    return palm_pos, np.tile(np.eye(3), (len(palm_pos), 1, 1)), np.zeros((len(palm_pos), dof))


@pytest.fixture(scope="module")
def firm_and_away(box_scene):
    """Grasp 0: firm (pads on the box faces); grasp 1: the same hand 20 cm farther back (open, away)."""
    return _grasps((0.0, 0.0, 0.0), (-0.2, 0.0, 0.0)), validate_grasps(box_scene, *_grasps((0.0, 0.0, 0.0), (-0.2, 0.0, 0.0)))


def test_firm_box_grasp_is_held_in_both_tests(firm_and_away):
    _, result = firm_and_away
    assert OUTCOMES[result.outcome[0]] == "held"
    assert result.lift[0] == HELD and np.all(result.push[0] == HELD)
    assert result.lift_displacement[0] < 0.01 and np.all(result.push_displacement[0] < 0.01)
    assert np.all(result.push_rotation_deg[0] < 5.0)
    assert result.pregrasp_depth[0] == 0.0


def test_open_hand_20_cm_away_drops_the_box(firm_and_away):
    _, result = firm_and_away
    assert OUTCOMES[result.outcome[1]] == "dropped"
    assert result.lift[1] == DROPPED  # falls under gravity: touches nothing, far below
    assert result.lift_displacement[1] > 0.05
    assert np.sum(result.push[1] == DROPPED) >= 5  # -x pushes it back onto the palm: slipped, not held
    assert not np.any(result.push[1] == HELD)


def test_a_finger_2_cm_inside_the_object_is_rejected_at_pregrasp(dora):
    # A long bar (along the approach axis, so backing off 3 cm keeps it there) whose bottom face is
    # 2 cm below the top of the left finger (at z = +0.04 m, 15 mm half-width): only that finger is
    # inside, 2 cm deep, across its pad normal (opening the finger does not take it out).
    bar = _box((0.27, 0.12, 0.065), (0.265, -0.06, 0.035 + 0.0325))
    scene = build_scene(dora, convex_pieces(bar).pieces, bar)
    result = validate_grasps(scene, *_grasps((0.0, 0.0, 0.0)))
    assert OUTCOMES[result.outcome[0]] == "pregrasp_penetration"
    assert result.outcome[0] == PREGRASP_PENETRATION
    assert 0.015 < result.pregrasp_depth[0] < 0.025
    assert result.lift[0] == NOT_RUN and np.all(result.push[0] == NOT_RUN)  # rejected: never simulated


def test_same_inputs_give_the_same_outcomes(box_scene, firm_and_away):
    grasps, first = firm_and_away
    again = validate_grasps(box_scene, *grasps, ValidationConfig(batch=1))  # other batching, same rollouts
    looped = validate_grasps(box_scene, *grasps, ValidationConfig(backend="loop"))  # a plain mj_step loop
    for other in (again, looped):
        for name in ("outcome", "lift", "push"):
            np.testing.assert_array_equal(getattr(other, name), getattr(first, name))
        for name in ("lift_displacement", "push_displacement", "close_displacement"):
            np.testing.assert_allclose(getattr(other, name), getattr(first, name), rtol=0, atol=1e-9)


def test_rollout_trajectory_is_the_validation_rollout(box_scene, firm_and_away):
    (palm_pos, palm_rot, q), result = firm_and_away
    config = ValidationConfig()
    trajectory = rollout_trajectory(box_scene, palm_pos[0], palm_rot[0], q[0], config)
    # recorded by the validation itself: the same lift, the same outcome and displacement
    assert trajectory.outcome == result.lift[0] == HELD
    np.testing.assert_allclose(trajectory.validation.lift_displacement, result.lift_displacement[:1], rtol=0, atol=1e-9)
    assert trajectory.phase[0] == "pregrasp" and trajectory.phase[-1] == "hold"
    assert {"approach", "close", "settle", "lift"} <= set(trajectory.phase)
    assert trajectory.states.shape == (len(trajectory.phase), box_scene.nstate)
    assert np.all(np.diff(trajectory.time) > 0)
    total = config.approach_s + config.close_s + config.settle_s + config.lift_s + config.hold_s
    assert abs(trajectory.time[-1] - total) < 1e-6
    lifted = box_scene.poses(trajectory.states[-1])[0][0] - box_scene.poses(trajectory.states[0])[0][0]
    assert abs(lifted[2] - config.lift_height) < 0.01  # the palm went up 10 cm
    with pytest.raises(ValidationError, match="tests: lift"):
        rollout_trajectory(box_scene, palm_pos[0], palm_rot[0], q[0], config, test="shake")


@pytest.mark.parametrize("name", ["dora", "allegro", "leap"])
def test_hand_at_rest_without_object_stays_still(name):
    hand = load_hand(name)
    scene = build_scene(hand)
    q = np.asarray(hand.q_star, float)
    for gravity, joint_tol in ((False, 1e-5), (True, 0.03)):  # servos sag a little under the links' weight
        state = hold_still(scene, np.zeros(3), np.eye(3), q, 1.0, gravity=gravity)
        assert np.all(np.isfinite(state))
        assert np.max(np.abs(scene.qpos(state)[scene.hand_qpos] - q)) < joint_tol
        assert np.max(np.abs(scene.qpos(state)[scene.palm_qpos[:3]])) < 2e-4  # the weld holds the palm
        assert scene.contacts(state)["self_depth"] == 0.0  # no link-link contact at rest
        later = hold_still(scene, np.zeros(3), np.eye(3), q, 1.5, gravity=gravity)
        assert np.max(np.abs(scene.qpos(later) - scene.qpos(state))) < 1e-3  # settled, not drifting


def test_scene_collides_hand_links_with_each_other_except_by_design(dora, box_scene):
    from hands.collision import build_self_collision

    model = box_scene.model
    hand_geoms = np.flatnonzero(box_scene.hand_geom)
    assert np.all(model.geom_contype[hand_geoms] == 1) and np.all(model.geom_conaffinity[hand_geoms] == 1)
    assert model.nexclude == len(build_self_collision(dora).excluded_body_pairs)
    # fingers closed far into each other overlap, and the scene sees it
    q = np.array([1.5, 1.5, 1.5, 1.5, 1.5, 1.5, 1.5, 1.5])
    state = box_scene.initial_state(np.array([-0.5, 0, 0]), np.eye(3), q)
    assert box_scene.contacts(state)["self_depth"] > 0.005


def test_pregrasp_backs_off_opens_and_squeezes(dora):
    config = ValidationConfig()
    pre, q_open, q_ready, q_target = pregrasp(dora, np.zeros(3), np.eye(3), np.zeros(8), config)
    np.testing.assert_allclose(pre, [-config.pregrasp_distance, 0, 0])  # approach axis +x
    flexion = [1, 2, 4, 5, 6, 7]  # the back (rotation) joints do not move the pads along their normals
    assert np.all(q_open[flexion] < 0) and np.all(q_ready[flexion] < 0) and np.all(q_target[flexion] > 0)
    last = [2, 5, 7]
    assert np.all(q_target[last] >= np.radians(config.squeeze_deg))


def test_pregrasp_opens_wrapping_pads_by_the_palm_back_off(dora):
    """A curled finger's pad faces back toward the palm: backing the palm off would push it into the
    object, so at pre-grasp it is opened that much more; when the palm arrives ("ready") every pad is
    open_distance back along its pad normal (palm frame), to 1 mm."""
    from planners.validate import _tip_kinematics

    config = ValidationConfig()
    q = np.array([0.0, 1.2, 1.0, 0.0, 1.2, 1.0, 1.2, 1.0])  # every finger curled
    _, normals, planned = _tip_kinematics(dora, q)
    facing_back = np.maximum(0.0, -(normals @ np.asarray(dora.approach_axis, float)))
    assert np.any(facing_back > 0.2)
    pre = pregrasp(dora, np.zeros(3), np.eye(3), q, config)

    def backed(q_fingers):
        return np.einsum("ij,ij->i", planned - _tip_kinematics(dora, q_fingers)[2], normals)

    np.testing.assert_allclose(backed(pre.q_ready), config.open_distance, atol=1e-3)
    np.testing.assert_allclose(backed(pre.q_open), config.open_distance + config.pregrasp_distance * facing_back, atol=1e-3)


def test_concave_object_is_decomposed_and_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("GPIS_GRASP_CACHE", str(tmp_path))
    bar = _box((0.08, 0.02, 0.02), (0.0, 0.0, 0.0))
    leg = _box((0.02, 0.06, 0.02), (0.03, 0.04, 0.0))
    ell = trimesh.util.concatenate([bar, leg])
    first = convex_pieces(ell)
    assert first.method == "coacd" and len(first.pieces) >= 2
    assert list(tmp_path.rglob("*.npz"))
    second = convex_pieces(ell)
    assert len(second.pieces) == len(first.pieces)
    for (v1, _), (v2, _) in zip(first.pieces, second.pieces):
        np.testing.assert_array_equal(v1, v2)
    assert convex_pieces(bar).method == "hull"


def test_bad_grasp_arrays_are_named_errors(box_scene):
    with pytest.raises(ValidationError, match="palm_pos"):
        validate_grasps(box_scene, np.zeros((1, 3)), np.eye(3)[None], np.zeros((1, 7)))
    with pytest.raises(ValidationError, match="NaN"):
        validate_grasps(box_scene, np.full((1, 3), np.nan), np.eye(3)[None], np.zeros((1, 8)))
    with pytest.raises(ValidationError, match="grasps"):
        select_grasps({"feasible": np.ones(2, bool), "converged": np.ones(2, bool)}, "best")


def test_a_limit_spreads_the_validated_grasps_over_the_pose_order():
    feasible = np.zeros(20, bool)
    feasible[[1, 3, 4, 8, 9, 12, 15, 19]] = True
    arrays = {"feasible": feasible, "converged": np.zeros(20, bool)}
    np.testing.assert_array_equal(select_grasps(arrays, "feasible", 3), [1, 9, 19])  # first, middle, last
    np.testing.assert_array_equal(select_grasps(arrays, "feasible", 8), np.flatnonzero(feasible))
    np.testing.assert_array_equal(select_grasps(arrays, "feasible", 50), np.flatnonzero(feasible))
    assert select_grasps(arrays, "feasible", 0).size == 0


# ------------------------------------------------------------------------- the commands, end to end

@pytest.fixture()
def sweep_dir(tmp_path, dora):
    """A hand-made sweep directory on the built-in rounded box (0.06 x 0.05 x 0.08 m): pose 0 pinches
    it across its 50 mm (the pads closed onto it), pose 1 is 20 cm away; both marked feasible."""
    from gpis_jax.objects import load_object, sample_surface

    source = load_object("box")
    samples = sample_surface(source, count=60, seed=0)
    centre = np.asarray(source.mesh.bounds.mean(0))
    palm_pos = np.array([centre - [0.215, 0, 0], centre - [0.415, 0, 0]])
    q = np.tile(np.array([0.0, 0.1, 0.0, 0.0, 0.1, 0.0, 0.1, 0.0]), (2, 1))
    arrays = {"palm_pos": palm_pos, "palm_rot": np.tile(np.eye(3), (2, 1, 1)), "q": q,
              "feasible": np.array([True, True]), "converged": np.array([True, False]), "quality": np.array([0.1, 0.05]),
              "contact_points": np.zeros((2, 3, 3)) + centre, "contact_normals": np.tile([0.0, 1.0, 0.0], (2, 3, 1)),
              "surface_points": np.asarray(samples.points)}
    summary = {"hand": {"name": "dora", "dof": 8, "fingers": list(dora.finger_names)},
               "object": {"name": "box", "source": "builtin"}, "method": "attractor", "config": {}}
    (tmp_path / "results.json").write_text(json.dumps(summary))
    np.savez(tmp_path / "grasps.npz", **arrays)
    return tmp_path


def test_validate_command_writes_its_files_once(sweep_dir, capsys):
    from planners.cli import main

    assert main(["validate", "--in", str(sweep_dir), "--quiet"]) == 0
    document = json.loads((sweep_dir / "validation.json").read_text())
    assert document["validated"] == 2 and document["tests"] == ["lift", "push"]
    with np.load(sweep_dir / "validation.npz") as stored:
        assert list(stored["index"]) == [0, 1]
        assert stored["outcome"][1] == DROPPED  # 20 cm away
        assert [str(n) for n in stored["outcome_names"]] == list(OUTCOMES)
    assert document["by_group"]["feasible"]["validated"] == 2
    assert sum(document["by_group"]["validated"]["outcomes"].values()) == 2
    before = (sweep_dir / "validation.json").read_bytes()
    assert main(["validate", "--in", str(sweep_dir), "--quiet"]) == 2  # never over an existing result
    assert "--force" in capsys.readouterr().err
    assert (sweep_dir / "validation.json").read_bytes() == before
    assert main(["validate", "--in", str(sweep_dir), "--quiet", "--force", "--tests", "lift", "--limit", "1"]) == 0
    document = json.loads((sweep_dir / "validation.json").read_text())
    assert document["validated"] == 1 and document["tests"] == ["lift"]
    with np.load(sweep_dir / "validation.npz") as stored:
        assert np.all(stored["push"] == NOT_RUN)
    assert main(["validate", "--in", str(sweep_dir), "--tests", "shake", "--force"]) == 2
    assert main(["validate", "--in", str(sweep_dir / "missing"), "--force"]) == 2
    assert "not a sweep directory" in capsys.readouterr().err


def test_validate_rejects_an_object_that_is_not_the_planned_one(sweep_dir, capsys):
    from planners.cli import main

    summary = json.loads((sweep_dir / "results.json").read_text())
    summary["object"] = {"name": "sphere", "source": "builtin"}
    (sweep_dir / "results.json").write_text(json.dumps(summary))
    assert main(["validate", "--in", str(sweep_dir), "--quiet"]) == 2
    assert "surface samples" in capsys.readouterr().err
    assert not (sweep_dir / "validation.json").exists()


def test_render_command_draws_a_non_blank_png(sweep_dir):
    from planners.cli import main

    out = sweep_dir / "grasp.png"
    assert main(["render", "--in", str(sweep_dir), "--index", "0", "--out", str(out), "--backend", "matplotlib"]) == 0
    pixels = matplotlib.image.imread(out)[..., :3]
    assert pixels.shape[0] > 100 and pixels.shape[1] > 100
    background = np.all(pixels > 0.97, axis=-1)  # white
    assert 0.01 < 1 - background.mean() < 0.9  # something drawn, not everything
    assert pixels.std() > 0.05
    orange = (pixels[..., 0] > 0.7) & (pixels[..., 1] > 0.4) & (pixels[..., 1] < 0.7) & (pixels[..., 2] < 0.35)
    assert orange.sum() > 200  # the object's points
    assert main(["render", "--in", str(sweep_dir), "--index", "0", "--out", str(out), "--backend", "matplotlib"]) == 2
    tiled = sweep_dir / "best.png"
    assert main(["render", "--in", str(sweep_dir), "--best", "2", "--out", str(tiled), "--backend", "matplotlib"]) == 0
    assert matplotlib.image.imread(tiled)[..., :3].std() > 0.05
    assert main(["render", "--in", str(sweep_dir), "--index", "7", "--out", str(sweep_dir / "x.png")]) == 2


SHORT_LIFT = ValidationConfig(tests="lift", approach_s=0.1, close_s=0.1, settle_s=0.0, lift_s=0.2, hold_s=0.1, check_s=0.1)


def test_video_of_a_validation_rollout(sweep_dir, monkeypatch):
    """A GIF (Pillow, always installed) of several distinct frames; MP4 through imageio-ffmpeg when it is
    installed, and in any case (no imageio-ffmpeg) the named error that says to install it."""
    import importlib.util

    from PIL import Image, ImageSequence

    from gpis_jax.errors import OptionError, ResultExistsError
    from planners import pictures

    gif = sweep_dir / "grasp.gif"
    video = pictures.render_video(sweep_dir, gif, index=0, config=SHORT_LIFT, backend="matplotlib", width=240, height=180)
    assert video.backend == "matplotlib" and video.test == "lift" and video.outcome in OUTCOMES
    assert gif.stat().st_size > 0
    with Image.open(gif) as image:
        frames = [np.asarray(frame.convert("RGB")) for frame in ImageSequence.Iterator(image)]
    assert frames[0].shape == (180, 240, 3)
    assert len({frame.tobytes() for frame in frames}) > 1  # it moves
    assert video.frames == 6  # pre-grasp, then one per check (0.1 s) of 0.2 s closing and 0.3 s lift + hold
    with pytest.raises(ResultExistsError):
        pictures.render_video(sweep_dir, gif, index=0, config=SHORT_LIFT, backend="matplotlib")

    mp4 = sweep_dir / "grasp.mp4"
    if importlib.util.find_spec("imageio_ffmpeg") is not None:
        pictures.render_video(sweep_dir, mp4, index=1, config=SHORT_LIFT, backend="matplotlib", width=240, height=180)
        import imageio_ffmpeg

        reader = imageio_ffmpeg.read_frames(str(mp4))
        next(reader)  # the metadata
        assert len({bytes(frame) for frame in reader}) > 1
        mp4.unlink()
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "imageio_ffmpeg" else find_spec(name, *a))
    with pytest.raises(OptionError, match="install imageio-ffmpeg"):
        pictures.render_video(sweep_dir, mp4, index=0, config=SHORT_LIFT)
    assert not mp4.exists()
    with pytest.raises(OptionError, match=r"\.mp4 .*\.gif"):
        pictures.render_video(sweep_dir, sweep_dir / "grasp.avi", index=0)
    with pytest.raises(ValidationError, match="--index 9"):
        pictures.render_video(sweep_dir, sweep_dir / "other.gif", index=9)
