"""A whole grid sweep: object -> GPIS, hand, palm grid, one batched plan, evaluation; and its files.

This is the library call behind ``gpis-grasp sweep`` and the notebook:

    from planners.sweep import run_sweep, write_sweep
    sweep = run_sweep("dora", "teacan")      # compute: returns data, writes nothing
    write_sweep(sweep, "out/dora_teacan")    # serialise: results.json, grasps.npz, success_map.png

The schemas of the files live beside :class:`planners.result.GraspResult` (``results_document``,
``result_arrays``); ``success_map.png`` is :func:`planners.figures.success_map`.
"""

from __future__ import annotations

import platform
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpis_jax import files
from gpis_jax import gpis as gp
from gpis_jax.errors import OptionError
from gpis_jax.fidelity import fidelity_guard
from gpis_jax.mesh_distance import MeshDistance
from gpis_jax.objects import dense_samples
from gpis_jax.pipeline import fit_object
from hands.kinematics import load_hand

from . import baseline
from .attempts import plan_attempts
from .batching import device_mesh
from .config import Config
from .grid import PalmGrid, attempt_rows, attempt_starts, palm_grid
from .planner import make_problem
from .result import GraspResult, best_attempts, result_arrays, results_document, summarize, torque_scale

SWEEP_FILES = ("results.json", "grasps.npz", "success_map.png")
METHODS = ("attractor", "baseline")


class Sweep(NamedTuple):
    """Everything a sweep produced (host data): summary (the ``results.json`` dict), result
    (per-pose :class:`GraspResult`), grid, gpis (the model planned on), hand, surface_points (m, 3),
    object_points (M, 3) the planner's object points (``Problem.object_points``; M = 0 or None: none)."""

    summary: dict
    result: GraspResult
    grid: PalmGrid
    gpis: gp.GPIS
    hand: object
    surface_points: np.ndarray
    object_points: np.ndarray | None = None


def device_description() -> str:
    """This process's first device, its kind and the number of local devices (e.g. ``gpu:NVIDIA H100 80GB HBM3
    (x86_64, 1 device(s))``; under jax.distributed each process describes its own devices)."""
    device = jax.local_devices()[0]
    kind = getattr(device, "device_kind", device.platform)
    return f"{device.platform}:{kind} ({platform.processor() or platform.machine()}, {jax.local_device_count()} device(s))"


class Prepared(NamedTuple):
    """One (hand, object) ready to plan: the fitted GPIS and its reports, the object's source, the
    palm grid, the planner's start poses (``starts``: the grid's ``[grid] attempts`` starts per point,
    :func:`planners.grid.attempt_starts`), the planning problem, the mesh's exact signed distance
    (None for point clouds), ``[evaluation] object_points`` area-weighted random points of the
    object's surface (a random subset of a cloud's points, padded; world frame, m; None when 0),
    checked against the hand's link geoms when judging, and when preparing started
    (``time.perf_counter``)."""

    model: gp.GPIS
    fit_report: gp.FitReport
    fidelity: dict
    samples: object
    source: object
    grid: PalmGrid
    starts: PalmGrid
    problem: object
    mesh_distance: MeshDistance | None
    object_points: np.ndarray | None
    started: float


def object_surface_points(source, count: int, seed: int) -> np.ndarray | None:
    """``count`` area-weighted random points of the object's surface (world frame, m; a random subset
    of a cloud's points, padded by repeating one when the cloud is smaller, so every object of a
    dataset has the same count and compiles alike); None when ``count`` is 0."""
    if not count:
        return None
    points = dense_samples(source, count, seed=seed).points
    if len(points) < count:
        points = np.concatenate([points, np.repeat(points[:1], count - len(points), axis=0)])
    return points


def planning_object_points(source, config: Config) -> np.ndarray | None:
    """The planner's object points (``Problem.object_points``: ``[planner] object_points`` of them,
    world frame, m; None when 0). Drawn with seed ``[gpis] sample_seed + 1``, so they are another
    sample than the judge's ``[evaluation] object_points`` (seed ``sample_seed``): the judge is not
    handed the very points the planner kept clear."""
    return object_surface_points(source, config.planner.object_points, config.gpis.sample_seed + 1)


def prepare_sweep(hand, object_spec: str, config: Config = Config(), *, scale: float | None = None,
                  name: str | None = None, dtype=jnp.float32) -> Prepared:
    """Fit the object's GPIS, check its fidelity (``fidelity_guard``), lay out the palm grid and build the
    problem. ``hand``: a loaded :class:`hands.kinematics.Hand` or a hand spec (name or TOML path)."""
    started = time.perf_counter()
    model, fit_report, samples, source = fit_object(object_spec, config.gpis, scale=scale, name=name)
    mesh_distance = MeshDistance(source.mesh, name=source.name) if source.mesh is not None else None
    fidelity = fidelity_guard(model, source, config.gpis, mesh_distance=mesh_distance)
    model = model.astype(dtype)
    hand = load_hand(hand) if isinstance(hand, str) else hand
    grid = palm_grid(hand, samples.points, np.asarray(model.centre), config.grid)
    problem = make_problem(hand, model, samples.points, dtype, object_points=planning_object_points(source, config))
    starts = attempt_starts(hand, grid, config.grid.attempts)
    object_points = object_surface_points(source, config.evaluation.object_points, config.gpis.sample_seed)
    return Prepared(model, fit_report, fidelity, samples, source, grid, starts, problem, mesh_distance, object_points,
                    started)


def judge(prepared: Prepared, states, config: Config) -> GraspResult:
    """The planner states of some of ``prepared``'s starts judged at every level
    (:func:`planners.result.summarize`; penetration on the mesh when there is one)."""
    return summarize(prepared.problem, states, config, mesh_distance=prepared.mesh_distance,
                     object_points=prepared.object_points)


def finish_sweep(prepared: Prepared, result: GraspResult, timing: dict, config: Config, *, method: str,
                 object_spec: str, planned=None, scale: float | None = None, dtype=jnp.float32) -> Sweep:
    """Keep one grasp per grid point of the judged starts (:func:`judge`) and build ``results.json``.

    ``result``: one row per grid pose, or one per start of ``prepared.starts`` (several attempts per
    grid pose: the best is kept, :func:`planners.result.best_attempts`, and the sweep's grid then
    holds the kept attempt's start rotation); ``planned``: which of those rows planned (None: all;
    ``planners.attempts``). ``timing``: as :func:`planners.result.results_document`."""
    problem, source, grid = prepared.problem, prepared.source, prepared.grid
    rows, points = int(np.shape(result.feasible)[0]), len(grid.palm_pos)
    attempts = rows // points
    result = best_attempts(result, attempts, planned, config.grid.keep)
    if attempts > 1:
        grid = grid._replace(palm_rot=prepared.starts.palm_rot[attempt_rows(result.attempt, points)])
    timing = dict(timing, wall_s_total=time.perf_counter() - prepared.started)
    timing.setdefault("rows", rows)
    summary = results_document(
        result, hand=problem.hand, object_name=source.name, object_source=source.source, method=method,
        fit_report=prepared.fit_report, torque_scale_m=torque_scale(problem.surface_points, problem.gpis.centre),
        timing=timing, device=device_description(), dtype=jnp.dtype(dtype).name, config=config,
        penetration_source="mesh" if prepared.mesh_distance is not None else "gpis", fidelity=prepared.fidelity,
        object_spec=str(object_spec), scale=scale)
    return Sweep(summary=summary, result=result, grid=grid, gpis=prepared.model, hand=problem.hand,
                 surface_points=np.asarray(prepared.samples.points), object_points=np.asarray(problem.object_points))


def run_sweep(hand_spec: str, object_spec: str, config: Config = Config(), *, method: str = "attractor",
              scale: float | None = None, name: str | None = None, dtype=jnp.float32, progress: bool = True,
              chunk_steps: int = 100, devices: int | None = 1, chunk: int | None = None) -> Sweep:
    """Plan from every pose of the grid in one batched run and evaluate the grasps (no files).

    ``method``: ``"attractor"`` (the paper's planner) or ``"baseline"`` (joint-space search).
    ``progress``: show a progress bar, updated every ``chunk_steps`` planning steps. ``name``: the
    object's name in the results (default: the built-in's name, or the file's; see ``object_name``).
    ``devices``: local devices the poses are split over (None: all; ``planners.batching``), ``chunk``:
    poses per device per batch (None: from free device memory).
    With several ``[grid] attempts`` per pose, ``[grid] retry`` says which plan (``planners.attempts``;
    the baseline searches from every start).
    The GPIS is first measured at held-out surface samples (``fidelity_guard``: written to
    ``results.json`` as ``gpis_fidelity``; a warning suggests ``--samples N`` when the fit is poor).
    """
    if method not in METHODS:
        raise OptionError(f"run_sweep: method {method!r} unknown; methods: {', '.join(METHODS)}")
    mesh = device_mesh(devices)
    prepared = prepare_sweep(hand_spec, object_spec, config, scale=scale, name=name, dtype=dtype)
    grid = prepared.grid
    starts = prepared.starts  # the same starts for both methods, so they are judged alike
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(grid.palm_pos), desc=f"{prepared.problem.hand.name} x {prepared.source.name}",
                   unit="start" if starts is not grid else "pose")

    def report(done, total, iterations):
        if bar is not None:
            bar.total, bar.n = total, done
            bar.set_postfix(step=iterations)
            bar.refresh()

    planned = None
    if method == "baseline":
        timing = {"iterations": 1}
        states = baseline.search(prepared.problem, starts.palm_pos, starts.palm_rot, config.baseline, config.planner,
                                 progress=lambda done, steps: report(done, len(starts.palm_pos), steps), timing=timing)
        result = judge(prepared, states, config)
    else:
        ((result, planned),), timing = plan_attempts(
            [prepared.problem], [starts], [len(grid.palm_pos)], lambda k, states: judge(prepared, states, config),
            config, mesh=mesh, chunk=chunk, progress=report,
            chunk_steps=chunk_steps)
    if bar is not None:
        bar.close()
    return finish_sweep(prepared, result, timing, config, method=method, object_spec=object_spec, planned=planned,
                        scale=scale, dtype=dtype)


def write_sweep(sweep: Sweep, out_dir, force: bool = False):
    """Write the three sweep files into ``out_dir`` (atomically; refuses to overwrite unless ``force``)."""
    from .figures import success_map

    out = files.check_writable(out_dir, SWEEP_FILES, force)
    return files.write_all(out, {
        "results.json": files.json_bytes(sweep.summary),
        "grasps.npz": files.npz_bytes(result_arrays(sweep.result, sweep.grid, sweep.surface_points)),
        "success_map.png": files.figure_bytes(success_map(sweep)),
    })
