"""A whole grid sweep: object -> GPIS, hand, palm grid, one batched plan, quality, result files.

This is the library call behind ``gpis-grasp sweep`` and the notebook:

    from planners.sweep import run_sweep, write_sweep
    sweep = run_sweep("dora", "teacan")
    write_sweep(sweep, "out/dora_teacan")

Files: ``results.json`` (hand, object, config, rates, step statistics, timings, device),
``grasps.npz`` (the per-pose arrays of :class:`planners.result.GraspResult` plus the grid and the
quality), ``success_map.png`` (azimuth x polar grid coloured by outcome, like Fig. 3).
"""

from __future__ import annotations

import dataclasses
import platform
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpis_jax import files as rio
from gpis_jax import gpis as gp
from gpis_jax.objects import load_object, sample_surface
from hands.kinematics import load_hand

from . import baseline
from .config import Config
from .grid import PalmGrid, palm_grid
from .planner import REASONS, make_problem, plan
from .quality import epsilon_jax, make_directions
from .result import GraspResult, summarize

SWEEP_FILES = ("results.json", "grasps.npz", "success_map.png")


class Sweep(NamedTuple):
    """Everything a sweep produced (host data)."""

    summary: dict
    result: GraspResult
    grid: PalmGrid
    quality: np.ndarray
    gpis: gp.GPIS
    hand: object
    surface_points: np.ndarray


def device_description() -> str:
    device = jax.devices()[0]
    kind = getattr(device, "device_kind", device.platform)
    return f"{device.platform}:{kind} ({platform.processor() or platform.machine()}, {jax.device_count()} device(s))"


def prepare_object(object_spec: str, config: Config, scale: float | None = None, dtype=jnp.float32):
    """Load, sample and fit an object: returns ``(gpis, fit_report, samples, source)``."""
    source = load_object(object_spec, scale=scale)
    samples = sample_surface(source, count=config.gpis.num_samples, seed=config.gpis.sample_seed)
    model, report = gp.fit(samples.points, samples.normals, config.gpis, where=source.name)
    return model.astype(dtype), report, samples, source


def grasp_quality(result: GraspResult, centre, torque_scale, config: Config) -> np.ndarray:
    """Ferrari-Canny epsilon (B,) of every pose's contacts (0 where the plan did not succeed)."""
    directions = make_directions()
    dtype = result.contact_points.dtype
    epsilon = jax.jit(jax.vmap(
        lambda p, n: epsilon_jax(p, -n, centre, torque_scale, mu=config.quality.friction,
                                 num_edges=config.quality.num_edges, directions=directions)
    ))(jnp.asarray(result.contact_points, dtype), jnp.asarray(result.contact_normals, dtype))
    return np.where(result.success, np.asarray(epsilon), 0.0)


def _statistics(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"count": 0}
    return {"count": int(values.size), "min": int(values.min()), "median": float(np.median(values)),
            "mean": float(values.mean()), "p90": float(np.percentile(values, 90)), "max": int(values.max())}


METHODS = ("attractor", "baseline")


def run_sweep(hand_spec: str, object_spec: str, config: Config = Config(), *, method: str = "attractor",
              scale: float | None = None, dtype=jnp.float32, progress: bool = True) -> Sweep:
    """Plan from every pose of the grid in one batched run and evaluate the grasps.

    ``method``: ``"attractor"`` (the paper's planner) or ``"baseline"`` (joint-space search).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    started = time.perf_counter()
    model, fit_report, samples, source = prepare_object(object_spec, config, scale, dtype)
    hand = load_hand(hand_spec)
    grid = palm_grid(hand, samples.points, np.asarray(model.centre), config.grid)
    problem = make_problem(hand, model, samples.points, dtype)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(grid.palm_pos), desc=f"{hand.name} x {source.name}", unit="pose")

    def report(done, iterations):
        if bar is not None:
            bar.n = done
            bar.set_postfix(step=iterations)
            bar.refresh()

    if method == "baseline":
        search_started = time.perf_counter()
        states = baseline.search(problem, grid.palm_pos, grid.palm_rot, config.baseline, config.planner, progress=report)
        jax.block_until_ready(states)
        timing = {"compile_s": float("nan"), "run_s": time.perf_counter() - search_started, "iterations": 1}
    else:
        states, timing = plan(problem, grid.palm_pos, grid.palm_rot, config.planner, progress=report)
    if bar is not None:
        bar.close()
    result = summarize(problem, states, config.planner)
    centre = np.asarray(model.centre)
    torque_scale = float(np.max(np.linalg.norm(samples.points - centre, axis=1)))
    quality = grasp_quality(result, jnp.asarray(centre, dtype), torque_scale, config)
    total_s = time.perf_counter() - started

    batch = len(grid.palm_pos)
    iterations = max(timing["iterations"], 1)
    reasons = {name: int(np.sum(result.reason == code)) for code, name in REASONS.items() if code}
    success_steps = result.steps[result.success]
    summary = {
        "hand": {"name": hand.name, "dof": int(hand.q_star.shape[0]), "fingers": list(hand.finger_names)},
        "object": {"name": source.name, "source": str(source.source)},
        "method": method,
        "poses": batch,
        "success_rate": float(result.success.mean()),
        "collision_free_rate": float(result.collision_free.mean()),
        "successes": int(result.success.sum()),
        "reasons": reasons,
        "steps_all": _statistics(result.steps),
        "steps_success": _statistics(success_steps),
        "quality_mean_success": float(quality[result.success].mean()) if result.success.any() else 0.0,
        "penetration_median_success_m": float(np.median(result.penetration[result.success])) if result.success.any() else None,
        "gpis": dataclasses.asdict(fit_report),
        "torque_scale_m": torque_scale,
        "timing": {
            "wall_s_total": total_s,
            "wall_s_plan_without_compile": timing["run_s"],
            "compile_s": timing["compile_s"],
            "loop_iterations": timing["iterations"],
            "us_per_loop_iteration": timing["run_s"] * 1e6 / iterations,
            "us_per_pose_step_amortised": timing["run_s"] * 1e6 / (iterations * batch),
        },
        "device": device_description(),
        "dtype": jnp.dtype(dtype).name,
        "config": config.to_dict(),
    }
    return Sweep(summary=summary, result=result, grid=grid, quality=quality, gpis=model, hand=hand,
                 surface_points=np.asarray(samples.points))


def sweep_arrays(sweep: Sweep) -> dict:
    """The per-pose arrays of a sweep, as written to ``grasps.npz``."""
    arrays = {name: np.asarray(value) for name, value in sweep.result._asdict().items()}
    arrays.update(
        azimuth=sweep.grid.azimuth, polar=sweep.grid.polar, initial_palm_pos=sweep.grid.palm_pos,
        initial_palm_rot=sweep.grid.palm_rot, radius=sweep.grid.radius, quality=sweep.quality,
        surface_points=sweep.surface_points, reason_names=np.array([REASONS[k] for k in sorted(REASONS)]),
    )
    return arrays


def write_sweep(sweep: Sweep, out_dir, force: bool = False):
    """Write the three sweep files into ``out_dir`` (atomically; refuses to overwrite unless ``force``)."""
    from .figures import success_map

    out = rio.check_writable(out_dir, SWEEP_FILES, force)
    files = {
        "results.json": rio.json_bytes(sweep.summary),
        "grasps.npz": rio.npz_bytes(sweep_arrays(sweep)),
        "success_map.png": rio.figure_bytes(success_map(sweep)),
    }
    return rio.write_all(out, files)
