"""Pictures of planned grasps (``gpis-grasp render``; issue 10): like the paper's Fig. 7, the hand at
the planned grasp, the object, the contact points and the object's normals there.

Drawn with :func:`hands.render.render_hand` (MuJoCo offscreen rendering, else its matplotlib
fallback): the object as a dense cloud of points on its mesh (the GPIS zero level for point-cloud
objects), the contact points (the fingertips) as red spheres and the object's outward GPIS normals
there as blue sticks; ``render_hand`` itself draws the fingertip pad normals. Several grasps
(``--best N``) are tiled into one PNG with their pose index, Ferrari-Canny quality and, when the
sweep directory holds a ``validation.npz``, their physics outcome.

World frame of the planning run, metres. Call :func:`hands.gl_backend.choose_gl_backend` before
anything imports ``mujoco`` to get GL rendering (the CLI does).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from gpis_jax import files
from gpis_jax.errors import ValidationError

NORMAL_LENGTH = 0.025  # m, drawn length of the object normals at the contacts
OBJECT_POINTS = 1500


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
