"""Pictures of planned grasps (``gpis-grasp render``; issue 10): like the paper's Fig. 7, the hand at
the planned grasp, the object, the contact points and the object's normals there.

Drawn with :func:`hands.render.render_hand` (MuJoCo offscreen rendering, else its matplotlib
fallback): the object as a dense cloud of points on its mesh (the GPIS zero level for point-cloud
objects), the contact points (the fingertips) as red spheres and the object's outward GPIS normals
there as blue sticks; ``render_hand`` itself draws the fingertip pad normals. Several grasps
(``--best N``) are tiled into one PNG with their pose index, Ferrari-Canny quality and, when the
sweep directory holds a ``validation.npz``, their physics outcome.

Videos (``render --video F.mp4``, :func:`render_video`): one grasp's validation rollout (pre-grasp,
approach, close, settle, then the lift and hold of test A), its states recorded by the validation
itself (:func:`planners.validate.rollout_trajectory`: the same scene and protocol, the one the
sweep's ``validation.json`` recorded). Frames are MuJoCo offscreen renderings of the validation
scene (the object as its collision pieces) from a fixed camera beside the approach axis; without
GL, each frame is the matplotlib drawing of :func:`hands.render.render_hand` (the object as points,
fixed axis limits). MP4 is encoded with imageio-ffmpeg (an optional package: without it a named
:class:`~gpis_jax.errors.OptionError` says to install it), an animated GIF with Pillow (installed
with matplotlib).

World frame of the planning run, metres. Call :func:`hands.gl_backend.choose_gl_backend` before
anything imports ``mujoco`` to get GL rendering (the CLI does).
"""

from __future__ import annotations

import importlib.util
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gpis_jax import files
from gpis_jax.errors import OptionError, ValidationError

NORMAL_LENGTH = 0.025  # m, drawn length of the object normals at the contacts
OBJECT_POINTS = 1500
VIDEO_POINTS = 600  # object points of a matplotlib video frame
VIDEO_ENCODERS = {".mp4": ("imageio_ffmpeg", "imageio-ffmpeg"), ".gif": ("PIL", "Pillow")}  # suffix: (module, package)


def object_cloud(mesh, count: int = OBJECT_POINTS, seed: int = 0) -> np.ndarray:
    """(count, 3) points on the mesh surface (m), area-uniform, seeded."""
    import trimesh

    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points, float)


def grasp_geoms(object_points, contact_points=None, contact_normals=None) -> list[dict]:
    """``extra_geoms`` of :func:`hands.render.render_hand` for one grasp (module docstring)."""
    geoms = [{"type": "points", "points": np.asarray(object_points, float), "size": 0.0012,
              "rgba": (0.85, 0.55, 0.2, 0.9)}]
    if contact_points is not None:
        for point, normal in zip(np.asarray(contact_points, float), np.asarray(contact_normals, float)):
            geoms.append({"type": "sphere", "pos": point, "radius": 0.004, "rgba": (0.9, 0.1, 0.1, 1.0)})
            geoms.append({"type": "capsule", "from": point, "to": point + NORMAL_LENGTH * normal, "radius": 0.0012,
                          "rgba": (0.1, 0.3, 0.9, 1.0)})
    return geoms


def pick_grasps(arrays: dict, *, index: int | None = None, best: int | None = None) -> np.ndarray:
    """Pose indices to draw: ``index`` alone, or the ``best`` feasible grasps by quality (the best
    converged ones, then any, when fewer are feasible)."""
    count = len(arrays["q"])
    if (index is None) == (best is None):
        raise ValidationError("give exactly one of --index K or --best N")
    if index is not None:
        if not 0 <= index < count:
            raise ValidationError(f"--index {index}: the sweep has poses 0..{count - 1}")
        return np.array([index])
    if best < 1:
        raise ValidationError(f"--best {best}: must be >= 1")
    quality = np.asarray(arrays.get("quality", np.zeros(count)), float)
    rank = (2 * np.asarray(arrays["feasible"], int) + np.asarray(arrays["converged"], int))
    order = np.lexsort((np.arange(count), -quality, -rank))
    return order[:best]


def _caption(arrays: dict, k: int, outcomes: dict) -> str:
    level = "feasible" if arrays["feasible"][k] else ("converged" if arrays["converged"][k] else "not converged")
    text = f"pose {k}: {level}, eps {float(arrays.get('quality', np.zeros(len(arrays['q'])))[k]):.3f}"
    if k in outcomes:
        text += f", physics: {outcomes[k]}"
    return text


def _validation_outcomes(sweep_dir) -> dict:
    path = Path(sweep_dir) / "validation.npz"
    if not path.is_file():
        return {}
    with np.load(path) as stored:
        names = [str(n) for n in stored["outcome_names"]]
        return {int(i): names[int(o)] for i, o in zip(stored["index"], stored["outcome"]) if o >= 0}


def render_grasps(sweep_dir, out_path, *, index: int | None = None, best: int | None = None,
                  hand_spec: str | None = None, scale: float | None = None, backend: str = "auto",
                  force: bool = False, width: int = 640, height: int = 480) -> tuple[Path, str, np.ndarray]:
    """Draw grasps of a sweep directory into one PNG ``out_path`` (atomically; an existing file only
    with ``force``). Returns (path, back end used, pose indices drawn)."""
    from hands.render import render_hand

    from .validate import load_sweep

    out_path = Path(out_path)
    if out_path.suffix.lower() != ".png":
        raise ValidationError(f"--out {out_path}: must be a .png file")
    files.check_writable(out_path.parent, [out_path.name], force)
    sweep = load_sweep(sweep_dir, hand_spec=hand_spec, scale=scale)
    arrays = sweep.arrays
    chosen = pick_grasps(arrays, index=index, best=best)
    cloud = object_cloud(sweep.mesh)
    outcomes = _validation_outcomes(sweep_dir)
    used = set()
    with tempfile.TemporaryDirectory() as folder:
        pictures = []
        for k in chosen:
            path = Path(folder) / f"grasp_{k}.png"
            geoms = grasp_geoms(cloud, arrays.get("contact_points", [None] * len(arrays["q"]))[k],
                                arrays.get("contact_normals", [None] * len(arrays["q"]))[k])
            used.add(render_hand(sweep.hand, path, q=arrays["q"][k], palm_pos=arrays["palm_pos"][k],
                                 palm_rot=arrays["palm_rot"][k], extra_geoms=geoms, backend=backend,
                                 width=width, height=height, title=_caption(arrays, int(k), outcomes)))
            pictures.append(path)
        if len(pictures) == 1 and "mujoco" not in used:
            data = pictures[0].read_bytes()
        else:
            data = files.figure_bytes(_tile(pictures, [_caption(arrays, int(k), outcomes) for k in chosen],
                                            f"{sweep.hand.name} x {sweep.object_name}"))
    files.write_all(out_path.parent, {out_path.name: data})
    return out_path, "+".join(sorted(used)), chosen


def _tile(pictures, captions, title):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.image
    import matplotlib.pyplot as plt

    count = len(pictures)
    columns = min(count, 3)
    rows = int(np.ceil(count / columns))
    figure, axes = plt.subplots(rows, columns, figsize=(4.5 * columns, 3.6 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, path, caption in zip(axes.ravel(), pictures, captions):
        ax.imshow(matplotlib.image.imread(path))
        ax.set_title(caption, fontsize=8)
    figure.suptitle(title)
    figure.tight_layout()
    return figure


# ------------------------------------------------------------------------------------------ videos

class Video(NamedTuple):
    """What :func:`render_video` wrote: path, back end of the frames ("mujoco" or "matplotlib"),
    frames (count), index (the pose), test and outcome (of that test, a name of OUTCOMES)."""

    path: Path
    backend: str
    frames: int
    index: int
    test: str
    outcome: str


def video_encoder(video_path) -> str:
    """The package that encodes ``video_path`` (by its suffix: .mp4 imageio-ffmpeg, .gif Pillow),
    checked to be installed; :class:`OptionError` for another suffix or a missing package."""
    path = Path(video_path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_ENCODERS:
        raise OptionError(f"--video {path}: must be a .mp4 (encoded with imageio-ffmpeg) or .gif (Pillow) file")
    module, package = VIDEO_ENCODERS[suffix]
    if importlib.util.find_spec(module) is None:
        raise OptionError(f"--video {path}: writing {suffix} needs the {package} package, which is not installed: "
                          f"install {package} (pip install {package}), or write an animated GIF (--video F.gif)")
    if module == "imageio_ffmpeg":
        import imageio_ffmpeg

        try:
            imageio_ffmpeg.get_ffmpeg_exe()
        except RuntimeError as error:
            raise OptionError(f"--video {path}: imageio-ffmpeg finds no ffmpeg executable ({error}); reinstall "
                              "imageio-ffmpeg (its wheels bundle one), or write an animated GIF (--video F.gif)") from None
    return package


def encode_video(frames, suffix: str, fps: float) -> bytes:
    """The bytes of a video of ``frames`` (T, H, W, 3) uint8 RGB at ``fps`` frames per second:
    ``suffix`` ".mp4" (H.264, yuv420p; H and W cropped to even) or ".gif" (looping)."""
    frames = [np.ascontiguousarray(np.asarray(frame, np.uint8)[..., :3]) for frame in frames]
    if not frames:
        raise ValidationError("a video needs at least one frame")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"video{suffix}"
        if suffix == ".gif":
            from PIL import Image

            images = [Image.fromarray(frame) for frame in frames]
            images[0].save(path, save_all=True, append_images=images[1:], duration=max(20, int(round(1000 / fps))),
                           loop=0)
        elif suffix == ".mp4":
            import imageio_ffmpeg

            height, width = (frames[0].shape[0] // 2) * 2, (frames[0].shape[1] // 2) * 2
            writer = imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps, codec="libx264",
                                                 pix_fmt_out="yuv420p", macro_block_size=1, ffmpeg_log_level="error")
            writer.send(None)
            for frame in frames:
                writer.send(np.ascontiguousarray(frame[:height, :width]))
            writer.close()
        else:
            raise OptionError(f"video suffix {suffix!r} unknown; suffixes: {', '.join(VIDEO_ENCODERS)}")
        return path.read_bytes()


def _side_camera(scene, palm_rot, low, high):
    """(lookat (3,), distance m, azimuth deg, elevation deg) of a camera that sees the box (low,
    high) from beside the approach axis, a little above, so that a lift shows as motion up the picture."""
    approach = np.asarray(palm_rot, float) @ np.asarray(scene.hand.approach_axis, float)
    side = np.cross(approach, [0.0, 0.0, 1.0])
    if np.linalg.norm(side) < 0.3:  # approaching along the vertical: look across the palm's up axis instead
        side = np.cross(np.asarray(palm_rot, float) @ np.asarray(scene.hand.up_axis, float), [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    extent = float(np.linalg.norm(high - low))
    return 0.5 * (low + high), max(extent, 0.05), float(np.degrees(np.arctan2(side[1], side[0]))), -15.0


def _caption_frame(frame, text):
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    left, top, right, bottom = draw.textbbox((6, 4), text)
    draw.rectangle((left - 3, top - 2, right + 3, bottom + 2), fill=(255, 255, 255))
    draw.text((6, 4), text, fill=(0, 0, 0))
    return np.asarray(image)


def _rollout_box(scene, trajectory) -> tuple[np.ndarray, np.ndarray]:
    """(low (3,), high (3,)) m: a box around every geom of the scene (hand and object; their centres
    +- bounding radii) in every recorded state."""
    import mujoco

    from .physics import STATE_SPEC

    data = mujoco.MjData(scene.model)
    shown = np.asarray(scene.model.geom_bodyid) > 0
    radius = np.asarray(scene.model.geom_rbound)[shown, None]
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    for state in trajectory.states:
        mujoco.mj_setState(scene.model, data, state, STATE_SPEC)
        mujoco.mj_kinematics(scene.model, data)
        centres = data.geom_xpos[shown]
        low, high = np.minimum(low, (centres - radius).min(0)), np.maximum(high, (centres + radius).max(0))
    return low, high


def _mujoco_frames(scene, trajectory, captions, width, height):
    import copy

    import mujoco

    from .physics import STATE_SPEC

    model = copy.deepcopy(scene.model)
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    data = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    palm_rot = scene.poses(trajectory.states[:1])[1][0]
    lookat, camera.distance, camera.azimuth, camera.elevation = _side_camera(scene, palm_rot,
                                                                             *_rollout_box(scene, trajectory))
    camera.lookat[:] = lookat
    renderer = mujoco.Renderer(model, height, width)
    frames = []
    try:
        for state, caption in zip(trajectory.states, captions):
            mujoco.mj_setState(model, data, state, STATE_SPEC)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera)
            frames.append(_caption_frame(renderer.render().copy(), caption))
    finally:
        renderer.close()
    return frames


def _matplotlib_frames(scene, trajectory, captions, mesh, width, height, points: int = VIDEO_POINTS):
    import matplotlib.image

    from hands.render import render_hand

    cloud = object_cloud(mesh, points) - scene.object_com  # the object's body frame (its rest pose: world axes)
    palm_pos, palm_rot, object_pos, object_rot = scene.poses(trajectory.states)
    posed = object_pos[:, None] + np.einsum("tij,nj->tni", object_rot, cloud)
    joints = scene.qpos(trajectory.states)[:, scene.hand_qpos]
    # render_hand's axis limits follow everything drawn: eight white points at the corners of the box
    # around the whole rollout hold them still
    low, high = _rollout_box(scene, trajectory)
    corners = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])])
    frames = []
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "frame.png"
        for t, caption in enumerate(captions):
            geoms = [{"type": "points", "points": posed[t], "size": 0.0012, "rgba": (0.85, 0.55, 0.2, 0.9)},
                     {"type": "points", "points": corners, "rgba": (1.0, 1.0, 1.0, 0.0)}]
            render_hand(scene.hand, path, q=joints[t], palm_pos=palm_pos[t], palm_rot=palm_rot[t], extra_geoms=geoms,
                        backend="matplotlib", width=width, height=height, title=caption)
            pixels = matplotlib.image.imread(path)[..., :3]
            frames.append(np.asarray(np.round(255 * pixels), np.uint8) if pixels.dtype != np.uint8 else pixels)
    return frames


def rollout_frames(scene, trajectory, mesh, *, title: str = "", backend: str = "auto", width: int = 640,
                   height: int = 480) -> tuple[list, str]:
    """(frames: T arrays (height, width, 3) uint8, back end used) of a validation rollout
    (:class:`planners.validate.Trajectory` in ``scene``; ``mesh``: the object's, for the matplotlib
    drawing). ``backend``: "auto" (MuJoCo offscreen, matplotlib if that fails), "mujoco" or
    "matplotlib". Each frame is captioned with ``title``, the phase and the time."""
    from .validate import OUTCOMES

    if backend not in ("auto", "mujoco", "matplotlib"):
        raise OptionError(f"backend {backend!r} unknown; backends: auto, mujoco, matplotlib")
    ending = f"{trajectory.test}: {OUTCOMES[trajectory.outcome]}"
    captions = [f"{title}{phase}, t = {time:.2f} s ({ending})" for phase, time in zip(trajectory.phase, trajectory.time)]
    if backend in ("auto", "mujoco"):
        try:
            return _mujoco_frames(scene, trajectory, captions, width, height), "mujoco"
        except Exception:  # no GL context (e.g. MUJOCO_GL=disable, EGL missing): fall back
            if backend == "mujoco":
                raise
    return _matplotlib_frames(scene, trajectory, captions, mesh, width, height), "matplotlib"


def check_video_writable(video_path, force: bool = False, frame_s: float | None = None) -> Path:
    """Refuse (before any work) a video path whose suffix or encoder is unavailable
    (:func:`video_encoder`) or that exists without ``force``, and a ``frame_s`` <= 0; returns it as a Path."""
    video_path = Path(video_path)
    if frame_s is not None and not frame_s > 0:
        raise OptionError(f"--video-frame-s {frame_s}: must be > 0 (simulated seconds per frame)")
    video_encoder(video_path)
    files.check_writable(video_path.parent, [video_path.name], force)
    return video_path


def render_video(sweep_dir, video_path, *, index: int, config=None, test: str = "lift",
                 frame_s: float | None = None, fps: float | None = None, hand_spec: str | None = None,
                 scale: float | None = None, backend: str = "auto", force: bool = False, width: int = 640,
                 height: int = 480) -> Video:
    """Write a video of pose ``index``'s validation rollout (module docstring) to ``video_path``
    (.mp4 or .gif; atomically, an existing file only with ``force``).

    ``config``: the :class:`~planners.config.ValidationConfig` (default: the one the sweep was
    validated with, :func:`planners.validate.recorded_protocol`); ``test``: "lift" or a push
    direction ("+x", ...); ``frame_s``: a frame every this long of simulated time (default: every
    ``check_s``, the validation's own checks); ``fps``: playback rate (default: real time)."""
    from .validate import OUTCOMES, load_sweep, recorded_protocol, rollout_trajectory, sweep_scene

    video_path = check_video_writable(video_path, force, frame_s)
    sweep = load_sweep(sweep_dir, hand_spec=hand_spec, scale=scale)
    k = int(pick_grasps(sweep.arrays, index=index)[0])
    config = recorded_protocol(sweep_dir, sweep.summary) if config is None else config
    scene, _ = sweep_scene(sweep, config)
    arrays = sweep.arrays
    trajectory = rollout_trajectory(scene, arrays["palm_pos"][k], arrays["palm_rot"][k], arrays["q"][k], config,
                                    test=test, frame_s=frame_s)
    frames, used = rollout_frames(scene, trajectory, sweep.mesh, title=f"{sweep.hand.name} x {sweep.object_name}, pose {k}: ",
                                  backend=backend, width=width, height=height)
    step = config.check_s if frame_s is None else frame_s
    data = encode_video(frames, video_path.suffix.lower(), fps if fps is not None else 1.0 / step)
    files.write_all(video_path.parent, {video_path.name: data})
    return Video(path=video_path, backend=used, frames=len(frames), index=k, test=test,
                 outcome=OUTCOMES[trajectory.outcome])
