"""How many poses run at once, and on which devices: the (object x pose) rows of a sweep in batches.

A sweep of one object and a dataset of many (``planners.dataset``) are both a list of *rows*, one
per (object, initial palm pose), planned by :func:`plan_rows`:

- rows run in batches of at most ``chunk`` rows per device: the batch is one array program over a
  stacked problem (:func:`planners.planner.stack_problems`, the objects' GPIS of one training size
  stacked along a leading axis; one object plans on its own plain problem), split along the row axis
  over a 1-D ``jax.sharding.Mesh`` of the chosen local devices (:func:`device_mesh`);
- the default ``chunk`` comes from free device memory: a batch whose compiled loop (XLA's own memory
  analysis) needs more than ``MEMORY_SHARE`` of what the device has free is split before it runs
  (:class:`planners.planner.BatchTooLarge`), so 100,000+ poses run in pieces instead of failing;
- ``on_object(k, states, timing)`` is called as soon as every row of object k is done (an object can
  span batches), so a caller streams results out while the rest still plans.

Results: a pose's plan does not depend on which batch or device it ran in except through float
rounding; the planner can amplify that rounding on poses whose trajectories are sensitive
(measured: float64, dora x teacan, 64 poses, 1 vs 4 forced CPU devices: 4 poses ended with another
reason; on the sphere nothing changed to 1e-9). The rates agree within that noise; see
tests/test_dataset.py and the README ("Many objects, many devices"). Where the rounding comes from
(measured on the 2-core CPU, jax 0.10, float32, 2026-12-24), so that bit-identical results across
device counts would need more than fixing one call:

- XLA's code for a row reduction depends on the batch size, not only on the row: the sum of 60
  floats per row (a GPIS kernel row) rounds differently at 13 of 14 batch sizes from 1 to 100 rows
  than in a batch of 128, a matrix-vector product with a shared operand at 9 of them, even arctan
  (sin, cos, arccos, exp, sqrt, small batched matrix products, the batched Cholesky: the same bits
  at every size);
- so the loop itself does: the same 64 poses stepped 30 times in a batch of 64 and of 80-128 rows
  differ in the last 8 rows of the 64 (bits only, at first), and in every row from 192 rows up;
  moving them 16 or 64 rows down the batch changes nothing, 1 or 5 rows does;
- a sharded loop (``shard_map``) of 16 rows per device gives the same bits on 2 and 4 devices, but
  not the bits of a single-device loop of the same 16 rows, even with the same Cholesky
  (multi-device CPU programs factorise without LAPACK, ``planners.ik.plain_cholesky``, which alone
  changes every row's bits).

Compaction re-packs the survivors into other batch sizes, and the devices split the rows into
other sizes again, so pose-for-pose identity would need one fixed block shape for every run and
the single-device run to go through the multi-device program (blocks stepped one after another:
on a GPU, whose loop iteration costs about the same for 1,000 rows as for 1, that multiplies the
planning time by the device count it is meant to divide).
"""

from __future__ import annotations

import os
from typing import Callable, NamedTuple

import jax
import numpy as np

from gpis_jax.errors import OptionError

from .config import PlannerConfig
from .planner import BatchTooLarge, Problem, plan, stack_problems

MEMORY_SHARE = 0.6  # a batch may use this share of the free device memory
MAX_CHUNK = 1 << 16  # rows per device per batch at most (the default when memory is not limiting)
MIN_CHUNK = 8  # below this a batch that does not fit is an error


def device_mesh(devices: int | None = None):
    """A 1-D mesh (axis ``"poses"``) over the first ``devices`` local devices (None: all of them).
    With one device the mesh is None: plain single-device arrays, no sharding machinery at all."""
    from jax.sharding import Mesh

    local = jax.local_devices()
    count = len(local) if devices is None else int(devices)
    if not 1 <= count <= len(local):
        raise OptionError(f"--devices {devices}: this process has {len(local)} local device(s) "
                          f"({local[0].platform}); choose 1..{len(local)}")
    return None if count == 1 else Mesh(np.array(local[:count]), ("poses",))


def mesh_size(mesh) -> int:
    return 1 if mesh is None else int(mesh.devices.size)


def free_device_bytes(device=None) -> int | None:
    """Free memory of a device in bytes: the allocator's limit minus what is in use (GPU), else the
    host's available memory shared by its local CPU devices (``/proc/meminfo``); None if unknown."""
    device = device or jax.local_devices()[0]
    stats = None
    try:
        stats = device.memory_stats()
    except Exception:  # noqa: BLE001 - CPU devices do not report
        stats = None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
    try:
        with open("/proc/meminfo") as handle:
            info = dict(line.split(":", 1) for line in handle)
        available = int(info["MemAvailable"].split()[0]) * 1024
    except (OSError, KeyError, ValueError):
        try:
            available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return None
    return available // max(len(jax.local_devices()), 1)


class Rows(NamedTuple):
    """The rows of a run: ``object_index`` (R,) int (into the problems list), ``pose_index`` (R,) int
    (the pose of that object), ``palm_pos`` (R, 3) m, ``palm_rot`` (R, 3, 3), world frame."""

    object_index: np.ndarray
    pose_index: np.ndarray
    palm_pos: np.ndarray
    palm_rot: np.ndarray


def plan_rows(problems: list[Problem], rows: Rows, config: PlannerConfig, *, mesh=None, chunk: int | None = None,
              on_object: Callable | None = None, progress: Callable | None = None, chunk_steps: int = 100,
              pad_to_bucket: bool = False):
    """Plan every row; returns ``(states per object (host PlannerState, poses in order), timing)``.

    ``chunk``: rows per device per batch (None: from free device memory, at most ``MAX_CHUNK``).
    ``on_object(k, states_k, timing_k)``: called once per object as soon as all its rows are done.
    ``progress(rows_done, steps)``: after every chunk of planning steps. ``timing``: compile_s,
    run_s, iterations (summed over batches), pose_steps, compiles, batches, devices, chunk (the
    rows per device finally used) and ``per_object`` (object -> the batch timing when it finished).
    ``pad_to_bucket``: pad each batch to its power-of-two bucket (:func:`planners.planner.plan`).
    """
    devices = mesh_size(mesh)
    if chunk is not None and chunk < 1:
        raise OptionError(f"--chunk must be >= 1 row per device, got {chunk}")
    per_device = MAX_CHUNK if chunk is None else int(chunk)
    limit = None
    if chunk is None:
        free = free_device_bytes(None if mesh is None else mesh.devices.flat[0])
        limit = None if free is None else int(MEMORY_SHARE * free)
    total = len(rows.object_index)
    counts = np.bincount(rows.object_index, minlength=len(problems))
    parts: dict[int, list] = {k: [] for k in range(len(problems))}
    timing = {"compile_s": 0.0, "run_s": 0.0, "iterations": 0, "pose_steps": 0, "compiles": 0, "batches": 0,
              "devices": devices, "per_object": {}}
    collected = np.zeros(len(problems), int)
    results: dict[int, object] = {}
    start = 0
    while start < total:
        stop = min(start + per_device * devices, total)
        batch = slice(start, stop)
        objects = np.unique(rows.object_index[batch])
        if len(objects) == 1:  # one object: its own plain problem (no gather)
            problem, index, local = problems[int(objects[0])], None, objects
        else:
            problem = stack_problems([problems[int(k)] for k in objects])
            index = np.searchsorted(objects, rows.object_index[batch])
            local = objects
        offset = start

        def done_in_batch(j, states, batch_timing, local=local, problem_rows=rows.object_index[batch]):
            k = int(local[j])
            parts[k].append(states)
            collected[k] += len(states.done)
            if collected[k] == counts[k]:
                whole = jax.tree_util.tree_map(lambda *leaves: np.concatenate(leaves), *parts.pop(k))
                results[k] = whole
                timing["per_object"][k] = dict(batch_timing)
                if on_object is not None:
                    on_object(k, whole, dict(batch_timing))

        def report(done, steps, offset=offset):
            if progress is not None:
                progress(offset + done, steps)

        try:
            _, batch_timing = plan(problem, rows.palm_pos[batch], rows.palm_rot[batch], config, progress=report,
                                   chunk_steps=chunk_steps, object_index=index, mesh=mesh, on_done=done_in_batch,
                                   memory_limit=limit, pad_to_bucket=pad_to_bucket)
        except BatchTooLarge as error:
            ran = error.rows // devices  # memory grows about linearly with the rows per device
            if ran <= MIN_CHUNK:
                raise OptionError(f"even {ran} poses per device do not fit the free device memory: {error}") from None
            per_device = max(MIN_CHUNK, min(int(ran * error.limit / error.needed * 0.9), ran // 2))
            continue
        for key in ("compile_s", "run_s", "iterations", "pose_steps", "compiles"):
            timing[key] += batch_timing[key]
        timing["batches"] += 1
        start = stop
    timing["chunk"] = per_device
    return [results[k] for k in range(len(problems))], timing

