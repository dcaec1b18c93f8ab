"""``gpis-grasp tables``: reproduce the paper's Tables I-III and Figs. 3, 8-10.

Runs (each once, shared between tables when their configs agree):
- Table I: attractor planner, ``dora`` and ``allegro``, on each object (``configs/table1.toml``);
- Table II: baseline vs attractor planner on the 3-finger hand (``configs/table2.toml``);
- Table III: mean Ferrari-Canny quality of the feasible grasps, CoF 0.6 (``configs/table3.toml``).
Writes ``DIR/tables.md``, ``DIR/tables.json``, per-run sweep files under ``DIR/runs/``, and
``DIR/fig3_<object>.png``, ``DIR/fig8.png``, ``DIR/fig9.png``, ``DIR/fig10.png``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gpis_jax import files  # noqa: E402

from .config import Config, load_config, with_poses  # noqa: E402
from .figures import quality_map  # noqa: E402
from .planner import make_problem, plan_trace  # noqa: E402
from .sweep import run_sweep, write_sweep  # noqa: E402

PAPER_OBJECTS = ("teacan", "mustard_bottle", "banana")
PAPER = {
    "table1": {"dora": {"teacan": 0.3925, "mustard_bottle": 0.415, "banana": 0.625},
               "allegro": {"teacan": 0.2025, "mustard_bottle": 0.105, "banana": 0.3275}},
    "table2": {"baseline": {"teacan": 0.205, "mustard_bottle": 0.02, "banana": 0.4825},
               "attractor": {"teacan": 0.3925, "mustard_bottle": 0.415, "banana": 0.625}},
    "table3": {"baseline": {"teacan": 0.094578, "mustard_bottle": 0.004929, "banana": 0.10446},
               "attractor": {"teacan": 0.272625, "mustard_bottle": 0.201174, "banana": 0.168635}},
}
TABLE_FILES = ("tables.md", "tables.json")
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"


def _table_config(name: str, base: Config, override: str | None) -> Config:
    if override:
        return base
    path = CONFIG_DIR / f"{name}.toml"
    return load_config(path) if path.is_file() else base


def _with_overrides(config: Config, poses: int | None, max_steps: int | None) -> Config:
    config = with_poses(config, poses)
    if max_steps is not None:
        config = config.replace(planner=dataclasses.replace(config.planner, max_steps=max_steps))
    return config


class _Runs:
    """Runs each (hand, object, method, config) once; writes its sweep files under runs/."""

    def __init__(self, out: Path, force: bool, progress: bool):
        self.out, self.force, self.progress, self.cache = out, force, progress, {}

    def get(self, hand, obj, method, config):
        key = (hand, obj, method, json.dumps(config.to_dict(), sort_keys=True))
        if key not in self.cache:
            sweep = run_sweep(hand, obj, config, method=method, progress=self.progress)
            name = f"{hand}_{Path(obj).stem}_{method}"
            write_sweep(sweep, self.out / "runs" / name, force=self.force)
            self.cache[key] = sweep
        return self.cache[key]


def _row(ours: dict, paper: dict | None, fmt) -> list[str]:
    cells = []
    for obj, value in ours.items():
        reference = None if paper is None else paper.get(obj)
        if reference is None:
            cells.append(f"{fmt(value)}")
        else:
            cells.append(f"{fmt(value)} (paper {fmt(reference)}, {'+' if value >= reference else ''}{fmt(value - reference)})")
    return cells


def _markdown_table(title, objects, rows, fmt):
    lines = [f"### {title}", "", "| | " + " | ".join(objects) + " |", "|---" * (len(objects) + 1) + "|"]
    for label, ours, paper in rows:
        lines.append(f"| {label} | " + " | ".join(_row(ours, paper, fmt)) + " |")
    return "\n".join(lines) + "\n"


def _percent(value):
    return f"{100 * value:.2f}%"


def _quality(value):
    return f"{value:.4f}"


def _run_facts(sweep) -> dict:
    s = sweep.summary
    return {"success_rate": s["success_rate"], "collision_free_rate": s["collision_free_rate"],
            "quality_mean_success": s["quality_mean_success"], "median_steps_success": s["steps_success"].get("median"),
            "us_per_pose_step": s["timing"]["us_per_pose_step_amortised"], "wall_s_plan": s["timing"]["wall_s_plan_without_compile"],
            "compile_s": s["timing"]["compile_s"], "poses": s["poses"], "device": s["device"]}


def fig3(obj, baseline, attractor):
    """Fig. 3: baseline and proposed side by side, coloured by quality, boxes on successes."""
    figure, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    vmax = max(float(baseline.quality.max()), float(attractor.quality.max()), 1e-6)
    for ax, sweep, label in ((axes[0], baseline, "baseline (joint-space search)"), (axes[1], attractor, "proposed (attractors)")):
        s = sweep.summary
        shown = quality_map(ax, sweep.quality, sweep.result.success, sweep.grid.azimuth, sweep.grid.polar,
                            f"{obj}, {s['hand']['name']}, {label}\nsuccess {100 * s['success_rate']:.2f}%, "
                            f"mean quality {s['quality_mean_success']:.4f}", vmax=vmax)
    figure.colorbar(shown, ax=axes, shrink=0.8, label="Ferrari-Canny epsilon")
    return figure


def trace_figures(sweep, config: Config):
    """Figs. 8-10 from a trace of the first successful pose (or pose 0) of a sweep."""
    index = int(np.argmax(sweep.result.success)) if sweep.result.success.any() else 0
    problem = make_problem(sweep.hand, sweep.gpis, sweep.surface_points, sweep.gpis.centre.dtype)
    steps = int(max(sweep.result.steps[index] + 20, 50))
    _, info = plan_trace(problem, sweep.grid.palm_pos[index], sweep.grid.palm_rot[index], config.planner, num_steps=steps)
    hand = sweep.hand
    colours = plt.cm.tab10(np.arange(hand.n_fingers))

    fig8 = plt.figure(figsize=(7, 6))
    ax = fig8.add_subplot(projection="3d")
    surface = np.asarray(sweep.surface_points)
    ax.scatter(*surface.T, s=4, color="grey", alpha=0.5, label="GPIS training points")
    for f in range(hand.n_fingers):
        ax.plot(*info.tip_pos[:, f].T, color=colours[f], label=f"fingertip {hand.finger_names[f]}")
        ax.plot(*info.attractors[:, f].T, color=colours[f], linestyle="--", label=f"attractor {hand.finger_names[f]}")
        ax.scatter(*info.tip_pos[0, f], color=colours[f], s=40)
        ax.scatter(*info.attractors[0, f], color=colours[f], s=40, marker="^")
    ax.set_title(f"Fig. 8: trajectories ({hand.name}, pose {index})")
    ax.legend(fontsize=6)

    dof = hand.dof
    cols = 4
    rows = int(np.ceil(dof / cols))
    fig9, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.2 * rows), squeeze=False)
    lower, upper = np.asarray(hand.q_lower), np.asarray(hand.q_upper)
    for k in range(rows * cols):
        a = axes[k // cols, k % cols]
        if k >= dof:
            a.axis("off")
            continue
        a.plot(info.q[:, k], color="tab:blue")
        a.axhline(lower[k], color="red")
        a.axhline(upper[k], color="red")
        a.set_title(hand.joint_names[k], fontsize=8)
    fig9.suptitle("Fig. 9: joint angles (rad) with limits over the iterations")
    fig9.tight_layout()

    fig10, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    top.plot(1e3 * info.position_error.mean(1))
    top.set_ylabel("mean position deviation (mm)")
    bottom.plot(np.degrees(info.normal_error.mean(1)))
    bottom.set_ylabel("mean normal deviation (deg)")
    bottom.set_xlabel("iteration")
    fig10.suptitle("Fig. 10: fingertip-attractor deviations")
    return fig8, fig9, fig10


def run_tables(args) -> dict:
    """The ``tables`` command (see the module docstring)."""
    out = files.check_writable(args.out, TABLE_FILES, args.force)
    base = load_config(args.config)
    objects = tuple(args.objects or PAPER_OBJECTS)
    configs = {name: _with_overrides(_table_config(name, base, args.config), args.poses, args.max_steps)
               for name in ("table1", "table2", "table3")}
    runs = _Runs(out, args.force, not args.quiet)
    labels = [Path(o).stem for o in objects]

    table1 = {hand: {label: runs.get(hand, obj, "attractor", configs["table1"]) for obj, label in zip(objects, labels)}
              for hand in ("dora", "allegro")}
    table2 = {method: {label: runs.get("dora", obj, method, configs["table2"]) for obj, label in zip(objects, labels)}
              for method in ("baseline", "attractor")}
    table3 = {method: {label: runs.get("dora", obj, method, configs["table3"]) for obj, label in zip(objects, labels)}
              for method in ("baseline", "attractor")}

    def rates(table, key):
        return {row: {label: sweep.summary[key] for label, sweep in cells.items()} for row, cells in table.items()}

    names = {"dora": "Dora-like (3 fingers, 8 DoF)", "allegro": "Allegro (16 DoF)", "baseline": "Baseline", "attractor": "Proposed"}
    md = ["# Reproduction of the paper's Tables I-III", "",
          "Ours beside the paper's (difference in brackets). Objects are our stand-ins unless paths were given.", ""]
    t1 = rates(table1, "success_rate")
    md.append(_markdown_table("Table I: planning success rate", labels,
                              [(names[h], t1[h], PAPER["table1"].get(h)) for h in t1], _percent))
    t1c = rates(table1, "collision_free_rate")
    md.append(_markdown_table("Table I (ours only): collision-free success rate (no hand link inside the object)", labels,
                              [(names[h], t1c[h], None) for h in t1c], _percent))
    t2 = rates(table2, "success_rate")
    md.append(_markdown_table("Table II: success rate, baseline vs proposed (3-finger hand)", labels,
                              [(names[m], t2[m], PAPER["table2"].get(m)) for m in t2], _percent))
    t3 = rates(table3, "quality_mean_success")
    md.append(_markdown_table("Table III: average quality of feasible grasps (Ferrari-Canny, CoF "
                              f"{configs['table3'].quality.friction})", labels,
                              [(names[m], t3[m], PAPER["table3"].get(m)) for m in t3], _quality))
    md.append("### Per run\n\n| hand | object | method | success | collision-free | mean quality | median steps | us/pose-step | planning s | compile s |\n|---|---|---|---|---|---|---|---|---|---|")
    per_run = []
    for (hand, obj, method, _), sweep in runs.cache.items():
        facts = _run_facts(sweep)
        per_run.append({"hand": hand, "object": obj, "method": method, **facts})
        md.append(f"| {hand} | {Path(obj).stem} | {method} | {_percent(facts['success_rate'])} | {_percent(facts['collision_free_rate'])} "
                  f"| {facts['quality_mean_success']:.4f} | {facts['median_steps_success']} | {facts['us_per_pose_step']:.1f} "
                  f"| {facts['wall_s_plan']:.1f} | {facts['compile_s']:.1f} |")
    md.append(f"\nDevice: {per_run[0]['device'] if per_run else '?'}\n")

    figures = {f"fig3_{label}.png": files.figure_bytes(fig3(label, table2["baseline"][label], table2["attractor"][label]))
               for label in labels}
    trace_source = table1["dora"][labels[0]]
    for name, figure in zip(("fig8.png", "fig9.png", "fig10.png"), trace_figures(trace_source, configs["table1"])):
        figures[name] = files.figure_bytes(figure)
    payload = {"paper": PAPER, "table1": t1, "table1_collision_free": t1c, "table2": t2, "table3": t3, "runs": per_run,
               "configs": {k: v.to_dict() for k, v in configs.items()}}
    files.write_all(out, {"tables.md": "\n".join(md).encode(), "tables.json": files.json_bytes(payload), **figures})
    print("\n".join(md))
    return payload
