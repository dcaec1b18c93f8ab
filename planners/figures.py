"""Figures (matplotlib, headless): the outcome map over the palm grid, the quality maps of Fig. 3
and the planning traces of Figs. 8-10. Each function returns a figure; callers serialise it."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

from .planner import STALLED, make_problem, plan_trace  # noqa: E402

OUTCOME_COLOURS = {"feasible": "#1a9850", "grasp, not feasible (collision or no force closure)": "#a6d96a",
                   "converged, not feasible": "#fee08b", "stalled": "#f46d43", "max steps / numerical failure": "#d73027"}


def outcome_codes(result) -> np.ndarray:
    """0..4 per pose, in the order of OUTCOME_COLOURS (the best level reached wins)."""
    codes = np.full(result.reason.shape, 4)
    codes[result.reason == STALLED] = 3
    codes[result.converged] = 2
    codes[result.on_surface & ~result.feasible] = 1
    codes[result.feasible] = 0
    return codes


def _grid_image(values, azimuth, polar):
    azimuths, polars = np.unique(azimuth), np.unique(polar)
    image = np.full((len(polars), len(azimuths)), np.nan)
    image[np.searchsorted(polars, polar), np.searchsorted(azimuths, azimuth)] = values
    return image, azimuths, polars


def _grid_axes(ax, azimuths, polars, title):
    ax.set_xticks(range(len(azimuths)))
    ax.set_xticklabels([f"{np.degrees(a):.0f}" for a in azimuths], rotation=90, fontsize=6)
    ax.set_yticks(range(len(polars)))
    ax.set_yticklabels([f"{np.degrees(p):.0f}" for p in polars], fontsize=6)
    ax.set_xlabel("azimuth theta (deg)")
    ax.set_ylabel("polar phi (deg)")
    ax.set_title(title, fontsize=9)


def success_map(sweep):
    """Azimuth x polar grid coloured by outcome (a sweep's ``success_map.png``)."""
    result, grid = sweep.result, sweep.grid
    image, azimuths, polars = _grid_image(outcome_codes(result), grid.azimuth, grid.polar)
    figure, ax = plt.subplots(figsize=(7.5, 6))
    ax.imshow(image, origin="lower", cmap=ListedColormap(list(OUTCOME_COLOURS.values())), vmin=-0.5, vmax=4.5)
    summary = sweep.summary
    _grid_axes(ax, azimuths, polars, f"{summary['hand']['name']} x {summary['object']['name']} ({summary['method']}): "
               f"feasible {100 * summary['feasible_rate']:.1f}%, converged {100 * summary['converged_rate']:.1f}%")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in OUTCOME_COLOURS.values()]
    ax.legend(handles, OUTCOME_COLOURS.keys(), loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=3, fontsize=7)
    return figure


def quality_map(ax, quality, success, azimuth, polar, title, vmax=None):
    """Fig. 3 panel: grid coloured by grasp quality, boxes on the poses where ``success`` (e.g. feasible)."""
    image, azimuths, polars = _grid_image(quality, azimuth, polar)
    shown = ax.imshow(image, origin="lower", cmap="viridis", vmin=0, vmax=vmax)
    ok, _, _ = _grid_image(success.astype(float), azimuth, polar)
    for i, j in zip(*np.nonzero(ok > 0.5)):
        ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="white", linewidth=0.8))
    _grid_axes(ax, azimuths, polars, title)
    return shown


def fig3(object_label, baseline, attractor):
    """Fig. 3: baseline and proposed sweeps side by side, coloured by quality, boxes on successes."""
    figure, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    vmax = max(float(baseline.result.quality.max()), float(attractor.result.quality.max()), 1e-6)
    for ax, sweep, label in ((axes[0], baseline, "baseline (joint-space search)"), (axes[1], attractor, "proposed (attractors)")):
        summary = sweep.summary
        shown = quality_map(ax, sweep.result.quality, sweep.result.feasible, sweep.grid.azimuth, sweep.grid.polar,
                            f"{object_label}, {summary['hand']['name']}, {label}\nfeasible {100 * summary['feasible_rate']:.2f}%, "
                            f"mean quality (feasible) {summary['quality_mean_feasible']:.4f}", vmax=vmax)
    figure.colorbar(shown, ax=axes, shrink=0.8, label="Ferrari-Canny epsilon")
    return figure


def trace_figures(sweep, planner_config):
    """Figs. 8-10 from a trace of the first converged pose (or pose 0) of a sweep: trajectories,
    joint angles with limits, deviations. Returns ``(fig8, fig9, fig10)``."""
    index = int(np.argmax(sweep.result.converged)) if sweep.result.converged.any() else 0
    problem = make_problem(sweep.hand, sweep.gpis, sweep.surface_points, sweep.gpis.centre.dtype,
                           object_points=sweep.object_points)
    steps = int(max(sweep.result.steps[index] + 20, 50))
    _, info = plan_trace(problem, sweep.grid.palm_pos[index], sweep.grid.palm_rot[index], planner_config, num_steps=steps)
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
