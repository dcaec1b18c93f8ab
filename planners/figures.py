"""Figures: the outcome map over the palm grid (Fig. 3) and planning traces (Figs. 8-10)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

from .planner import CONVERGED, STALLED  # noqa: E402

OUTCOME_COLOURS = {"success, collision-free": "#1a9850", "success, link penetration": "#a6d96a",
                   "converged, joints out of limits": "#fee08b", "stalled": "#f46d43", "max steps / numerical failure": "#d73027"}


def outcome_codes(result) -> np.ndarray:
    """0..4 per pose, in the order of OUTCOME_COLOURS."""
    codes = np.full(result.reason.shape, 4)
    codes[result.reason == STALLED] = 3
    codes[(result.reason == CONVERGED) & ~result.success] = 2
    codes[result.success & ~result.collision_free] = 1
    codes[result.collision_free] = 0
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
               f"success {100 * summary['success_rate']:.1f}%, collision-free {100 * summary['collision_free_rate']:.1f}%")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in OUTCOME_COLOURS.values()]
    ax.legend(handles, OUTCOME_COLOURS.keys(), loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=3, fontsize=7)
    return figure


def quality_map(ax, quality, success, azimuth, polar, title, vmax=None):
    """Fig. 3 panel: grid coloured by grasp quality, boxes on successful poses."""
    image, azimuths, polars = _grid_image(quality, azimuth, polar)
    shown = ax.imshow(image, origin="lower", cmap="viridis", vmin=0, vmax=vmax)
    ok, _, _ = _grid_image(success.astype(float), azimuth, polar)
    for i, j in zip(*np.nonzero(ok > 0.5)):
        ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="white", linewidth=0.8))
    _grid_axes(ax, azimuths, polars, title)
    return shown
