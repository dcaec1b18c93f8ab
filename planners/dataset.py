"""Many objects x many hands in one run: the dataset sweep behind ``gpis-grasp sweep`` with several
``--object``/``--hand`` or ``--objects DIR``.

    gpis-grasp sweep --hand dora --hand allegro --objects meshes/ --out runs/ [--devices N] [--resume]

What it does, per hand: every object's GPIS is fitted and its palm grid laid out (the objects of
one training size, ``[gpis] num_samples``, stack), then all (object x pose) rows plan as one array
program split over the local devices (``planners.batching.plan_rows``: a 1-D ``jax.sharding.Mesh``
along the rows, batches sized from free device memory or ``--chunk``; with several ``[grid] attempts``
and ``retry = "failed"`` one such program per attempt round, ``planners.attempts``). Each object's files are
written (atomically) as soon as its last pose is done, so a preempted job loses at most the objects
still planning; ``--resume`` skips every (hand, object) whose files are complete and were made with
the same config and method.

Files (``OUT``):
- ``OUT/<hand>/<object>/``: ``results.json``, ``grasps.npz``, ``success_map.png``, exactly the
  files of a single sweep (``planners.sweep.write_sweep``);
- ``OUT/summary.json``: rates per (hand, object), per hand and per object (pooled over poses, and the
  mean over objects), overall; throughput per hand (poses/s per device, feasible grasps/s); failed
  objects with their error; the config;
- ``OUT/summary.md``: the same as markdown tables; ``OUT/grasps.csv``: one row per planned pose of
  every pair (palm pose as position + quaternion wxyz, joints, contacts, level flags, quality), for
  learning pipelines; ``OUT/runs/process-<i>.json``: what each process planned and how long it took,
  one record per run (a resumed run adds its own).

Several hosts: under ``jax.distributed`` (:func:`initialize_distributed`; the coordinator, process
count and id from flags, or JAX's own detection of SLURM/Open MPI/... environments) every process
takes the (hand, object) pairs ``i, i + P, i + 2P, ...`` of the sorted list, plans them on its own
local devices and writes their directories; after a barrier (``multihost_utils.sync_global_devices``)
process 0 merges everything on disk into the summary files. ``OUT`` must be a file system all hosts
share (as on a cluster); the summary is built from the files, never from memory, so a resumed or
multi-process run writes the same summary as one uninterrupted single-process run.

Objects whose file cannot be read or fitted (a broken mesh in a folder of hundreds) are reported in
``summary.json`` (``failed``) and skipped; the other objects still plan. The CLI exits 2 afterwards.
"""

from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gpis_jax import files
from gpis_jax.errors import GraspInputError, OptionError, ResultExistsError
from gpis_jax.objects import BUILTIN_OBJECTS, SUPPORTED_EXTENSIONS, object_name
from hands.kinematics import load_hand

from . import baseline
from .attempts import plan_attempts
from .batching import device_mesh, mesh_size
from .config import Config
from .result import LEVELS
from .sweep import METHODS, SWEEP_FILES, device_description, finish_sweep, judge, prepare_sweep, write_sweep

SUMMARY_FILES = ("summary.json", "summary.md", "grasps.csv")
RATE_KEYS = ("feasible_rate", "converged_rate", "collision_free_rate", "self_collision_free_rate", "force_closure_rate")


class DatasetObject(NamedTuple):
    """One object of a dataset: its ``spec`` (built-in name or path) and the ``name`` its results go by."""

    spec: str
    name: str


def dataset_objects(specs=(), folder: str | None = None) -> list[DatasetObject]:
    """The objects of a run: ``specs`` (built-in names or paths, in order) then every mesh or cloud file
    under ``folder`` (recursively, sorted by path). Names follow :func:`gpis_jax.objects.object_name`
    (a YCB-style ``025_mug/google_16k/textured.obj`` is ``025_mug``); when several files under
    ``folder`` give one name, the first in path order is kept (YCB: ``google_16k`` before ``poisson``
    and ``tsdf``). Raises :class:`OptionError` for an empty or missing folder and for two
    ``specs`` with one name."""
    objects, names = [], {}
    for spec in specs:
        name = object_name(spec)
        if name in names:
            raise OptionError(f"--object {spec} and --object {names[name]} are both named {name!r}; "
                              "results would collide (rename one of the files)")
        names[name] = spec
        objects.append(DatasetObject(str(spec), name))
    if folder is not None:
        root = Path(folder).expanduser()
        if not root.is_dir():
            raise OptionError(f"--objects {folder}: not a directory")
        found = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in SUPPORTED_EXTENSIONS
                       and not any(part.startswith(".") for part in p.relative_to(root).parts))
        if not found:
            raise OptionError(f"--objects {folder}: no mesh or point-cloud file "
                              f"({', '.join(SUPPORTED_EXTENSIONS)}) in it")
        for path in found:
            name = object_name(path)
            if name not in names:
                names[name] = str(path)
                objects.append(DatasetObject(str(path), name))
    if not objects:
        raise OptionError(f"no objects: give --object NAME|PATH (built-ins: {', '.join(BUILTIN_OBJECTS)}) or --objects DIR")
    return objects


def pair_dir(out_dir, hand_name: str, object_name: str) -> Path:
    return Path(out_dir) / hand_name / object_name


def finished(directory: Path, config: Config, method: str) -> bool:
    """Whether ``directory`` holds a complete sweep of this config and method (the resume test).
    Raises :class:`ResultExistsError` if it holds one made with another config or method."""
    if not all((directory / name).exists() for name in SWEEP_FILES):
        return False
    try:
        document = json.loads((directory / "results.json").read_text())
    except (OSError, ValueError):
        return False  # half-written by something else: plan it again
    if document.get("method") != method or document.get("config") != json.loads(files.json_bytes(config.to_dict())):
        raise ResultExistsError(f"{directory} holds a sweep made with another config or method; --resume only "
                                "continues the same run: pass --force to replace it, or choose another --out")
    return True


def initialize_distributed(coordinator: str | None = None, num_processes: int | None = None,
                           process_id: int | None = None) -> None:
    """``jax.distributed.initialize`` with the given coordinator ``host:port``, process count and id;
    None leaves each to JAX's own cluster detection (SLURM, Open MPI, ...). Call before any JAX work."""
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)


def _barrier(name: str) -> None:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def run_dataset(hands, objects: list[DatasetObject], config: Config, out_dir, *, method: str = "attractor",
                devices: int | None = None, chunk: int | None = None, resume: bool = False, force: bool = False,
                scale: float | None = None, dtype=jnp.float32, progress: bool = True, log=print) -> dict:
    """Plan every (hand, object) pair, writing each pair's files as it finishes and then the summary.

    ``hands``: hand specs; ``objects``: :func:`dataset_objects`. ``devices``/``chunk``: as
    ``planners.batching`` (None: every local device; rows per device from free memory). ``resume``:
    skip finished pairs (:func:`finished`); ``force``: overwrite existing pairs. Returns the summary
    (the ``summary.json`` dict; process 0's, others get their own run record). Checks everything it
    can (hands, names, existing files) before planning anything.
    """
    if method not in METHODS:
        raise OptionError(f"method {method!r} unknown; methods: {', '.join(METHODS)}")
    if resume and force:
        raise OptionError("--resume and --force exclude each other (resume keeps finished pairs, force replaces them)")
    out = Path(out_dir)
    files.check_creatable(out)
    loaded = {}
    for spec in hands:
        hand = load_hand(spec)
        if hand.name in loaded:
            raise OptionError(f"hand {hand.name!r} given twice")
        loaded[hand.name] = (spec, hand)
    pairs = [(hand_name, obj) for hand_name in loaded for obj in objects]
    if not (resume or force):
        files.check_writable(out, SUMMARY_FILES, False)
        for hand_name, obj in pairs:
            files.check_writable(pair_dir(out, hand_name, obj.name), SWEEP_FILES, False)
    index, count = jax.process_index(), jax.process_count()
    # meet once while every process is still starting: this sets up the collectives' context (gloo on
    # CPU), whose set-up would time out after 30 s if first needed when one process finishes early
    _barrier("gpis-grasp dataset: start")
    mine = [pair for i, pair in enumerate(pairs) if i % count == index]
    todo = [pair for pair in mine if not (resume and finished(pair_dir(out, pair[0], pair[1].name), config, method))]
    skipped = len(mine) - len(todo)
    mesh = device_mesh(devices)
    record = {"process": index, "processes": count, "devices": mesh_size(mesh), "device": device_description(),
              "planned": [], "resumed_skipped": skipped, "failed": [], "hands": {}}
    if skipped:
        log(f"resume: {skipped} of {len(mine)} (hand, object) pairs already done, skipped")
    for hand_name, (spec, hand) in loaded.items():
        wanted = [obj for name, obj in todo if name == hand_name]
        if wanted:
            record["hands"][hand_name] = _plan_hand(hand, wanted, config, out, method=method, mesh=mesh, chunk=chunk,
                                                    scale=scale, dtype=dtype, progress=progress, record=record, log=log)
    record_path = out / "runs" / f"process-{index}.json"  # every run of this process on OUT, oldest first
    earlier = json.loads(record_path.read_text())["runs"] if record_path.exists() else []
    files.write_all(out / "runs", {record_path.name: files.json_bytes({"runs": earlier + [record]})})
    _barrier("gpis-grasp dataset: pairs written")
    if index != 0:
        return record
    summary = dataset_summary(out, [name for name in loaded], objects, method=method, config=config)
    write_summary(summary, out)
    return summary


def _plan_hand(hand, objects, config, out, *, method, mesh, chunk, scale, dtype, progress, record, log) -> dict:
    """Plan one hand on its objects (one stacked, sharded run), writing each object as it finishes."""
    started = time.perf_counter()
    prepared, kept = [], []
    for obj in objects:
        try:
            prepared.append(prepare_sweep(hand, obj.spec, config, scale=scale, name=obj.name, dtype=dtype))
            kept.append(obj)
        except GraspInputError as error:  # one broken file must not sink a dataset
            record["failed"].append({"hand": hand.name, "object": obj.name, "spec": obj.spec, "error": str(error)})
            log(f"error: {hand.name} x {obj.name}: {error} (skipped)")
    if not prepared:
        return {"objects": 0}
    groups: dict[tuple, list[int]] = {}  # objects of one GPIS training size stack
    for k, item in enumerate(prepared):
        groups.setdefault((np.shape(item.problem.surface_points), jnp.result_type(item.problem.surface_points).name), []).append(k)
    bar = None
    starts = [item.starts for item in prepared]  # the same starts for both methods
    total = sum(len(item.palm_pos) for item in starts)
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=f"{hand.name} x {len(prepared)} objects", unit="start")
    written = [0]

    def write(k, result, planned, timing):
        sweep = finish_sweep(prepared[k], result, timing, config, method=method, object_spec=kept[k].spec,
                             planned=planned, scale=scale, dtype=dtype)
        write_sweep(sweep, pair_dir(out, hand.name, kept[k].name), force=True)  # refused up front if not wanted
        record["planned"].append({"hand": hand.name, "object": kept[k].name, "feasible_rate": sweep.summary["feasible_rate"]})
        written[0] += 1
        if bar is not None:
            bar.set_postfix(written=written[0])

    timing = {"rows": 0, "run_s": 0.0, "compile_s": 0.0, "batches": 0, "devices": mesh_size(mesh)}
    done_before = [0]
    for number, members in enumerate(groups.values()):
        later = sum(len(starts[k].palm_pos) for group in list(groups.values())[number + 1:] for k in group)

        def report(done, group_total, steps, base=done_before[0], later=later):
            if bar is not None:  # with retry = "failed" the rows to plan become known round by round
                bar.total, bar.n = base + group_total + later, base + done
                bar.refresh()

        if method == "baseline":  # the joint-space search runs per object, on one device, from every start
            for k in members:
                start_poses, searched = starts[k], {"iterations": 1}
                states = baseline.search(prepared[k].problem, start_poses.palm_pos, start_poses.palm_rot, config.baseline,
                                         config.planner, timing=searched)
                states = jax.tree_util.tree_map(np.asarray, states)
                timing["run_s"] += searched["run_s"]
                timing["compile_s"] += searched["compile_s"]
                timing["rows"] += len(start_poses.palm_pos)
                write(k, judge(prepared[k], states, config), None, searched)
            done_before[0] += sum(len(starts[k].palm_pos) for k in members)
        else:
            _, group_timing = plan_attempts(
                [prepared[k].problem for k in members], [starts[k] for k in members],
                [len(prepared[k].grid.palm_pos) for k in members],
                lambda j, states, members=members: judge(prepared[members[j]], states, config), config,
                mesh=mesh, chunk=chunk, progress=report,
                on_object=lambda j, result, planned, t, members=members: write(members[j], result, planned, t))
            for key in ("run_s", "compile_s", "batches", "rows"):
                timing[key] += group_timing[key]
            timing["chunk"] = group_timing["chunk"]
            done_before[0] += group_timing["rows"]
    if bar is not None:
        bar.close()
    timing["wall_s"] = time.perf_counter() - started
    timing["objects"] = len(prepared)
    timing["poses_per_s_per_device"] = timing["rows"] / max(timing["run_s"], 1e-9) / timing["devices"]
    points = sum(len(item.grid.palm_pos) for item in prepared)
    log(f"{hand.name}: {len(prepared)} objects, {points} grid poses, {timing['rows']} starts planned in {timing['wall_s']:.1f} s "
        f"({timing['run_s']:.1f} s planning, {timing['compile_s']:.1f} s compile, "
        f"{timing['poses_per_s_per_device']:.0f} poses/s per device on {timing['devices']} device(s))")
    return timing


def _rates(flags: dict, poses: int) -> dict:
    """Pooled rates of several pairs: ``flags`` level -> count of poses."""
    return {f"{level}_rate": (flags[level] / poses if poses else None) for level in flags} | {"poses": poses}


def dataset_summary(out_dir, hand_names, objects: list[DatasetObject], *, method: str, config: Config) -> dict:
    """The ``summary.json`` dict, built from the pairs' files on disk (``results.json``, ``grasps.npz``)
    and the processes' run records: per pair, per hand, per object, overall."""
    out = Path(out_dir)
    pairs, missing = [], []
    pooled = {"hand": {}, "object": {}, "overall": {}}
    for hand_name in hand_names:
        for obj in objects:
            directory = pair_dir(out, hand_name, obj.name)
            if not (directory / "results.json").exists():
                missing.append({"hand": hand_name, "object": obj.name})
                continue
            document = json.loads((directory / "results.json").read_text())
            with np.load(directory / "grasps.npz") as arrays:
                counts = {level: int(np.sum(arrays[level])) for level in LEVELS}
            poses = int(document["poses"])
            pairs.append({"hand": hand_name, "object": obj.name, "dir": str(directory.relative_to(out)),
                          **{key: document[key] for key in RATE_KEYS},
                          "quality_mean_feasible": document["quality_mean_feasible"],
                          "penetration_median_feasible_m": document["penetration_median_feasible_m"],
                          "poses": poses, "counts": counts})
            for group, key in (("hand", hand_name), ("object", obj.name), ("overall", "all")):
                entry = pooled[group].setdefault(key, {"poses": 0, "pairs": 0, "feasible_rates": [],
                                                       "counts": dict.fromkeys(LEVELS, 0)})
                entry["poses"] += poses
                entry["pairs"] += 1
                entry["feasible_rates"].append(document["feasible_rate"])
                for level in LEVELS:
                    entry["counts"][level] += counts[level]

    def finish(entry):
        return {"pairs": entry["pairs"], "poses": entry["poses"], "feasible": entry["counts"]["feasible"],
                "feasible_rate": entry["counts"]["feasible"] / entry["poses"] if entry["poses"] else None,
                "converged_rate": entry["counts"]["converged"] / entry["poses"] if entry["poses"] else None,
                "feasible_rate_mean_over_pairs": float(np.mean(entry["feasible_rates"])) if entry["feasible_rates"] else None}

    runs = [json.loads(p.read_text())["runs"] for p in sorted((out / "runs").glob("process-*.json"))]
    records = [run[-1] for run in runs]  # each process's latest run
    failed = [item for record in records for item in record.get("failed", [])]
    throughput = {}
    for process_runs in runs:
        for number, record in enumerate(process_runs):
            for hand_name, timing in record.get("hands", {}).items():
                if timing.get("objects"):
                    throughput[f"{hand_name}@process-{record['process']}/run-{number}"] = {
                        key: timing.get(key) for key in ("objects", "rows", "devices", "wall_s", "run_s", "compile_s",
                                                         "poses_per_s_per_device", "chunk", "batches")}
    return {
        "method": method,
        "hands": list(hand_names),
        "objects": [obj._asdict() for obj in objects],
        "pairs": pairs,
        "by_hand": {key: finish(entry) for key, entry in pooled["hand"].items()},
        "by_object": {key: finish(entry) for key, entry in pooled["object"].items()},
        "overall": finish(pooled["overall"]["all"]) if pooled["overall"] else None,
        "missing": missing,
        "failed": failed,
        "throughput": throughput,
        "processes": len(records),
        "config": config.to_dict(),
    }


def _percent(value) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def summary_markdown(summary: dict) -> str:
    """``summary.md``: feasible (converged) per hand x object, then per hand and overall."""
    objects = [obj["name"] for obj in summary["objects"]]
    cell = {(p["hand"], p["object"]): f"{_percent(p['feasible_rate'])} ({_percent(p['converged_rate'])})"
            for p in summary["pairs"]}
    lines = [f"# Dataset sweep ({summary['method']}): feasible (converged) share of poses", "",
             "| object | " + " | ".join(summary["hands"]) + " |", "|---|" + "---|" * len(summary["hands"])]
    for name in objects:
        lines.append(f"| {name} | " + " | ".join(cell.get((hand, name), "-") for hand in summary["hands"]) + " |")
    lines += ["", "| hand | pairs | poses | feasible (pooled) | mean over objects | converged |", "|---|---|---|---|---|---|"]
    for hand, entry in summary["by_hand"].items():
        lines.append(f"| {hand} | {entry['pairs']} | {entry['poses']} | {_percent(entry['feasible_rate'])} | "
                     f"{_percent(entry['feasible_rate_mean_over_pairs'])} | {_percent(entry['converged_rate'])} |")
    if summary["overall"]:
        entry = summary["overall"]
        lines.append(f"| all | {entry['pairs']} | {entry['poses']} | {_percent(entry['feasible_rate'])} | "
                     f"{_percent(entry['feasible_rate_mean_over_pairs'])} | {_percent(entry['converged_rate'])} |")
    if summary["throughput"]:
        lines += ["", "| hand @ process / run | objects | poses | devices | planning s | compile s | poses/s per device |",
                  "|---|---|---|---|---|---|---|"]
        for key, t in summary["throughput"].items():
            lines.append(f"| {key} | {t['objects']} | {t['rows']} | {t['devices']} | {t['run_s']:.2f} | "
                         f"{t['compile_s']:.2f} | {t['poses_per_s_per_device']:.0f} |")
    for title, items in (("Failed", summary["failed"]), ("Missing", summary["missing"])):
        if items:
            lines += ["", f"{title}: " + "; ".join(f"{i['hand']} x {i['object']}" + (f" ({i['error']})" if "error" in i else "")
                                                   for i in items)]
    return "\n".join(lines) + "\n"


def _quaternion_wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions (B, 4), w >= 0, of rotation matrices (B, 3, 3) (MuJoCo's own conversion)."""
    import mujoco

    quats = np.zeros((len(rotation), 4))
    for quat, matrix in zip(quats, rotation):
        mujoco.mju_mat2Quat(quat, np.asarray(matrix, np.float64).reshape(9))
    return quats * np.where(quats[:, :1] < 0, -1.0, 1.0)


CSV_COLUMNS = ("hand", "object", "pose", *LEVELS, "reason", "steps", "attempt", "quality", "penetration_m", "self_penetration_m",
               "palm_x", "palm_y", "palm_z", "palm_qw", "palm_qx", "palm_qy", "palm_qz", "q", "contacts", "contact_normals")


def grasps_csv(out_dir, summary: dict) -> bytes:
    """``grasps.csv``: one row per pose of every pair in the summary (world frame, metres, radians;
    ``q`` the joints in the hand's order, ``contacts``/``contact_normals`` the fingertips' x y z in
    finger order, each a space-separated list; ``attempt`` the start kept, ``[grid] attempts``)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for pair in summary["pairs"]:
        with np.load(Path(out_dir) / pair["dir"] / "grasps.npz") as a:
            names = list(a["reason_names"])
            quats = _quaternion_wxyz(a["palm_rot"])
            for i in range(len(a["feasible"])):
                writer.writerow([pair["hand"], pair["object"], i, *(int(a[level][i]) for level in LEVELS),
                                 names[int(a["reason"][i])], int(a["steps"][i]),
                                 int(a["attempt"][i]) if "attempt" in a else 0, f"{a['quality'][i]:.6g}",
                                 f"{a['penetration'][i]:.6g}", f"{a['self_penetration'][i]:.6g}",
                                 *(f"{x:.6g}" for x in a["palm_pos"][i]), *(f"{x:.6g}" for x in quats[i]),
                                 " ".join(f"{x:.6g}" for x in a["q"][i]),
                                 " ".join(f"{x:.6g}" for x in a["contact_points"][i].reshape(-1)),
                                 " ".join(f"{x:.6g}" for x in a["contact_normals"][i].reshape(-1))])
    return buffer.getvalue().encode()


def write_summary(summary: dict, out_dir) -> list[Path]:
    """Write ``summary.json``, ``summary.md`` and ``grasps.csv`` (atomically; they are derived from
    the pairs' files, so a later run of the same dataset rewrites them)."""
    return files.write_all(Path(out_dir), {"summary.json": files.json_bytes(summary),
                                           "summary.md": summary_markdown(summary).encode(),
                                           "grasps.csv": grasps_csv(out_dir, summary)})
