"""Pictures of a hand (PNG): MuJoCo offscreen rendering, or a matplotlib 3-D drawing as fallback.

MuJoCo picks its OpenGL platform when ``mujoco`` is first imported; nothing here sets it at import
(a missing back end would break ``import mujoco`` for planning too). Commands that render call
:func:`hands.gl_backend.choose_gl_backend` first, which tries EGL, then OSMesa; in Python, set
``MUJOCO_GL`` yourself before importing mujoco, or call that function first. Without a usable GL
context :func:`render_hand` falls back to matplotlib (and says so once on stderr), which
draws capsules and cylinders as thick segments, boxes as wireframes, spheres and meshes as dots,
fingertip sites as red dots and their contact normals as arrows.

Host-side only (MuJoCo C kinematics; nothing here is traced). World frame, metres.
"""

from __future__ import annotations

import copy
import os
import sys
from pathlib import Path

import mujoco
import numpy as np

from gpis_jax.errors import OptionError

BACKENDS = ("auto", "mujoco", "matplotlib")
_NORMAL_LENGTH = 0.03  # m, drawn length of fingertip normals


def _posed_model(hand, palm_pos, palm_rot, q):
    """A copy of the host model with the palm placed at the pose, and MjData at q (kinematics done)."""
    model = copy.deepcopy(hand.mj_model)
    palm = next(b for b in range(1, model.nbody) if model.body_parentid[b] == 0)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(palm_rot, float).reshape(9))
    model.body_pos[palm] = palm_pos
    model.body_quat[palm] = quat
    data = mujoco.MjData(model)
    data.qpos[np.asarray(hand.qpos_adr)] = q
    mujoco.mj_kinematics(model, data)
    return model, data


def _tips(hand, data):
    sites = np.asarray(hand.tip_site_ids)
    axes = np.asarray(hand.tip_normal_axes, float)
    rot = data.site_xmat[sites].reshape(-1, 3, 3)
    return data.site_xpos[sites].copy(), np.einsum("nij,nj->ni", rot, axes)


def _check_extra(extra_geoms):
    checked = []
    for index, geom in enumerate(extra_geoms or ()):
        kind = geom.get("type")
        need = {"sphere": ("pos", "radius"), "box": ("pos", "size"), "capsule": ("from", "to", "radius"),
                "points": ("points",)}
        if kind not in need:
            raise OptionError(f"extra_geoms[{index}]: type {kind!r} unknown; types: {', '.join(need)}")
        missing = [k for k in need[kind] if k not in geom]
        if missing:
            raise OptionError(f"extra_geoms[{index}] ({kind}): missing {', '.join(missing)}")
        checked.append(geom)
    return checked


def _view_angles(hand, data):
    """Free-camera azimuth and elevation (deg) looking at the palm's front from a side above it."""
    palm = next(b for b in range(1, data.xmat.shape[0]) if hand.mj_model.body_parentid[b] == 0)
    rot = data.xmat[palm].reshape(3, 3)
    approach, up = rot @ np.asarray(hand.approach_axis, float), rot @ np.asarray(hand.up_axis, float)
    forward = -approach + 0.8 * np.cross(approach, up) - 0.4 * up
    forward /= np.linalg.norm(forward)
    azimuth = np.degrees(np.arctan2(forward[1], forward[0]))
    return float(azimuth), float(np.degrees(np.arcsin(np.clip(forward[2], -1.0, 1.0))))


def _render_mujoco(hand, model, data, tips, normals, extra, out_path, width, height):
    renderer = mujoco.Renderer(model, height, width)
    try:
        points = data.geom_xpos[model.geom_bodyid > 0]
        centre = 0.5 * (points.min(0) + points.max(0))
        extent = float(np.max(points.max(0) - points.min(0)))
        camera = mujoco.MjvCamera()
        camera.lookat[:] = centre
        camera.distance = 2.2 * max(extent, 0.05)
        camera.azimuth, camera.elevation = _view_angles(hand, data)
        renderer.update_scene(data, camera)
        scene = renderer.scene

        def add(kind, size, pos, mat, rgba):
            if scene.ngeom >= scene.maxgeom:
                return None
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, kind, np.asarray(size, float), np.asarray(pos, float),
                                np.asarray(mat, float).reshape(9), np.asarray(rgba, np.float32))
            scene.ngeom += 1
            return geom

        eye = np.eye(3)
        for tip, normal in zip(tips, normals):
            geom = add(mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), eye, (1.0, 0.2, 0.2, 1.0))
            if geom is not None:
                mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, 0.002, tip, tip + _NORMAL_LENGTH * normal)
        for item in extra:
            rgba = item.get("rgba", (0.3, 0.6, 1.0, 0.6))
            if item["type"] == "sphere":
                add(mujoco.mjtGeom.mjGEOM_SPHERE, [item["radius"]] * 3, item["pos"], eye, rgba)
            elif item["type"] == "box":
                add(mujoco.mjtGeom.mjGEOM_BOX, item["size"], item["pos"], item.get("rot", eye), rgba)
            elif item["type"] == "capsule":
                geom = add(mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), eye, rgba)
                if geom is not None:
                    mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, item["radius"],
                                         np.asarray(item["from"], float), np.asarray(item["to"], float))
            else:
                radius = item.get("size", 0.002)
                for point in np.asarray(item["points"], float).reshape(-1, 3):
                    add(mujoco.mjtGeom.mjGEOM_SPHERE, [radius] * 3, point, eye, rgba)
        pixels = renderer.render()
    finally:
        renderer.close()
    import matplotlib.image

    matplotlib.image.imsave(out_path, pixels)


_FALLBACK_SAID = []


def _say_fallback(error):
    """One line on stderr, once per process, when MuJoCo cannot render and matplotlib draws instead."""
    if not _FALLBACK_SAID:
        _FALLBACK_SAID.append(True)
        print(f"note: MuJoCo offscreen rendering unavailable (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}: "
              f"{type(error).__name__}); drawing with matplotlib", file=sys.stderr)


def _box_edges(centre, rot, half):
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    corners = centre + corners @ rot.T
    return [(corners[a], corners[b]) for a in range(8) for b in range(a + 1, 8)
            if bin(a ^ b).count("1") == 1]


def _render_matplotlib(hand, model, data, tips, normals, extra, out_path, width, height, title):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    figure = plt.figure(figsize=(width / 100, height / 100), dpi=100)
    axes = figure.add_subplot(projection="3d")
    drawn = []
    types = mujoco.mjtGeom
    for geom in range(model.ngeom):
        if model.geom_bodyid[geom] == 0:
            continue
        pos, rot, size = data.geom_xpos[geom], data.geom_xmat[geom].reshape(3, 3), model.geom_size[geom]
        rgba = model.geom_rgba[geom]
        colour = tuple(np.clip(rgba[:3] * 0.8, 0, 1))
        kind = model.geom_type[geom]
        if kind == types.mjGEOM_BOX:
            for a, b in _box_edges(pos, rot, size):
                axes.plot(*np.stack([a, b]).T, color=colour, linewidth=1.0)
            drawn.append(pos + np.outer([-1.0, 1.0], np.abs(rot) @ size))
        elif kind in (types.mjGEOM_CAPSULE, types.mjGEOM_CYLINDER):
            ends = pos + np.outer([-1.0, 1.0], rot[:, 2] * size[1])
            axes.plot(*ends.T, color=colour, linewidth=max(2.0, 600 * size[0]), solid_capstyle="round")
            drawn.append(ends)
        elif kind in (types.mjGEOM_SPHERE, types.mjGEOM_ELLIPSOID):
            axes.scatter(*pos, color=colour, s=(600 * size[0]) ** 2)
            drawn.append(pos[None])
        elif kind == types.mjGEOM_MESH:
            mesh = model.geom_dataid[geom]
            vert = model.mesh_vert[model.mesh_vertadr[mesh]:model.mesh_vertadr[mesh] + model.mesh_vertnum[mesh]]
            points = pos + vert[:: max(1, len(vert) // 200)] @ rot.T
            axes.scatter(*points.T, color=colour, s=1)
            drawn.append(points)
    axes.scatter(*tips.T, color="red", s=20, depthshade=False)
    axes.quiver(*tips.T, *(normals * _NORMAL_LENGTH).T, color="red", linewidth=1.5)
    drawn += [tips, tips + normals * _NORMAL_LENGTH]
    for item in extra:
        colour = tuple(item.get("rgba", (0.3, 0.6, 1.0, 0.6))[:3])
        if item["type"] == "points":
            points = np.asarray(item["points"], float).reshape(-1, 3)
            axes.scatter(*points.T, color=colour, s=2)
            drawn.append(points)
        elif item["type"] == "sphere":
            direction = np.random.default_rng(0).normal(size=(400, 3))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            points = np.asarray(item["pos"], float) + item["radius"] * direction
            axes.scatter(*points.T, color=colour, s=1)
            drawn.append(points)
        elif item["type"] == "box":
            pos, rot = np.asarray(item["pos"], float), np.asarray(item.get("rot", np.eye(3)), float)
            for a, b in _box_edges(pos, rot, np.asarray(item["size"], float)):
                axes.plot(*np.stack([a, b]).T, color=colour)
            drawn.append(pos[None])
        else:
            ends = np.stack([item["from"], item["to"]]).astype(float)
            axes.plot(*ends.T, color=colour, linewidth=max(2.0, 600 * item["radius"]))
            drawn.append(ends)
    points = np.concatenate(drawn)
    centre, half = 0.5 * (points.min(0) + points.max(0)), 0.5 * float(np.max(points.max(0) - points.min(0)))
    for setter, c in zip((axes.set_xlim, axes.set_ylim, axes.set_zlim), centre):
        setter(c - half, c + half)
    axes.set_box_aspect((1, 1, 1))
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.set_zlabel("z (m)")
    axes.set_title(title if title is not None else hand.name)
    figure.tight_layout()
    figure.savefig(out_path)
    plt.close(figure)


def render_hand(hand, out_path, q=None, palm_pos=None, palm_rot=None, extra_geoms=None, *,
                backend: str = "auto", width: int = 640, height: int = 480, title: str | None = None) -> str:
    """Write a PNG of ``hand`` at joint angles ``q`` (dof,) rad (default q*) and palm pose
    (``palm_pos`` (3,) m, ``palm_rot`` (3, 3); default identity at the origin).

    ``extra_geoms``: optional list of dicts in the world frame, e.g. an object or contacts:
    ``{"type": "sphere", "pos", "radius"}``, ``{"type": "box", "pos", "size" (half extents),
    "rot" (optional 3x3)}``, ``{"type": "capsule", "from", "to", "radius"}``,
    ``{"type": "points", "points" (N, 3), "size" (optional radius)}``; each may give ``"rgba"``.
    ``backend``: "auto" (MuJoCo offscreen, matplotlib if that fails), "mujoco" or "matplotlib".
    Returns the backend used ("mujoco" or "matplotlib").
    """
    if backend not in BACKENDS:
        raise OptionError(f"backend {backend!r} unknown; backends: {', '.join(BACKENDS)}")
    q = np.asarray(hand.q_star if q is None else q, float)
    if q.shape != (hand.dof,):
        raise OptionError(f"q must have shape ({hand.dof},) for hand {hand.name!r}, got {q.shape}")
    palm_pos = np.zeros(3) if palm_pos is None else np.asarray(palm_pos, float)
    palm_rot = np.eye(3) if palm_rot is None else np.asarray(palm_rot, float)
    extra = _check_extra(extra_geoms)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    model, data = _posed_model(hand, palm_pos, palm_rot, q)
    tips, normals = _tips(hand, data)
    if backend in ("auto", "mujoco"):
        try:
            _render_mujoco(hand, model, data, tips, normals, extra, out_path, width, height)
            return "mujoco"
        except Exception as error:  # no GL context (e.g. EGL missing): fall back
            if backend == "mujoco":
                raise
            _say_fallback(error)
    _render_matplotlib(hand, model, data, tips, normals, extra, out_path, width, height, title)
    return "matplotlib"
