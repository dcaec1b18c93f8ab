"""Scale-out: a many-object dataset sweep versus device count (issue 14; the multi-GPU run of issue 15).

    python -m benchmarks.scaleout [--objects 20] [--poses 400] [--hand dora] [--devices 1,2,4] --out FILE.json

The dataset: the five built-in objects and the two procedural scan-like shapes (bowl, mug), each at
scales 1, 0.8 and 1.25 (written as OBJ files into a temporary folder), the first ``--objects`` of
them. For each device count the whole dataset runs through ``planners.dataset.run_dataset`` in this
process (forced CPU devices: start it with ``XLA_FLAGS=--xla_force_host_platform_device_count=4``),
then once more with ``resume=True`` (every pair finished: it must plan nothing). Reported per device
count: wall time, planning and compile time, poses/s (and per device), feasible grasps/s, scaling
efficiency against 1 device, and the agreement with the 1-device run pose for pose (same reason,
same feasible flag; the planner amplifies float rounding on some poses, planners/batching.py).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # from a checkout: benchmarks.* importable

import numpy as np  # noqa: E402

from benchmarks.harness import parse_list, write_results  # noqa: E402

SCALES = (1.0, 0.8, 1.25)
SHAPES = ("teacan", "mustard_bottle", "banana", "sphere", "box", "bowl", "mug")


def dataset_folder(folder: Path, count: int) -> list[str]:
    """Write the first ``count`` objects (shape x scale) as OBJ files; returns their paths."""
    from gpis_jax.objects import make_object
    from gpis_jax.procedural import procedural_shape

    paths = []
    for scale in SCALES:
        for shape in SHAPES:
            if len(paths) == count:
                return paths
            mesh = (procedural_shape(shape).mesh if shape in ("bowl", "mug") else make_object(shape)).copy()
            mesh.apply_scale(scale)
            path = folder / f"{shape}_x{scale:g}.obj"
            mesh.export(path)
            paths.append(str(path))
    return paths


def main(argv=None):
    import jax

    from planners.config import apply_overrides, load_config
    from planners.dataset import dataset_objects, run_dataset
    from planners.sweep import device_description

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=20)
    parser.add_argument("--poses", type=int, default=400)
    parser.add_argument("--hand", default="dora")
    parser.add_argument("--devices", default=None, help="comma-separated device counts (default: 1 and all local devices)")
    parser.add_argument("--keep", default=None, help="keep the sweeps in this folder (default: a temporary one)")
    parser.add_argument("--config", default=None, help="a config file (or shipped name) for every sweep (default: the defaults)")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    local = jax.local_device_count()
    counts = parse_list(args.devices, int) if args.devices else sorted({1, local})
    work = Path(args.keep or tempfile.mkdtemp(prefix="scaleout-"))
    (work / "objects").mkdir(parents=True, exist_ok=True)
    objects = dataset_objects([], str(work / "objects")) if list((work / "objects").glob("*.obj")) else None
    if objects is None or len(objects) != args.objects:
        dataset_folder(work / "objects", args.objects)
        objects = dataset_objects([], str(work / "objects"))
    config = apply_overrides(load_config(args.config), poses=args.poses)
    rows, reference = [], None
    for devices in counts:
        out = work / f"devices-{devices}"
        started = time.perf_counter()
        summary = run_dataset([args.hand], objects, config, out, devices=devices, progress=False, force=True)
        wall = time.perf_counter() - started
        resumed_started = time.perf_counter()
        resumed = run_dataset([args.hand], objects, config, out, devices=devices, progress=False, resume=True)
        resume_s = time.perf_counter() - resumed_started
        record = json.loads((out / "runs" / "process-0.json").read_text())["runs"][-1]
        timing = list(summary["throughput"].values())[-1]  # this (last planning) run
        outcome = {}
        for pair in summary["pairs"]:
            with np.load(out / pair["dir"] / "grasps.npz") as a:
                outcome[pair["object"]] = (a["reason"].copy(), a["feasible"].copy())
        if reference is None:
            reference = outcome
        same_reason = np.mean(np.concatenate([outcome[k][0] == reference[k][0] for k in outcome]))
        same_feasible = np.mean(np.concatenate([outcome[k][1] == reference[k][1] for k in outcome]))
        poses = summary["overall"]["poses"]
        row = {"devices": devices, "objects": len(summary["pairs"]), "poses": poses, "wall_s": wall,
               "plan_s": timing.get("run_s"), "compile_s": timing.get("compile_s"), "chunk": timing.get("chunk"),
               "poses_per_s": poses / timing["run_s"], "poses_per_s_per_device": poses / timing["run_s"] / devices,
               "feasible": summary["overall"]["feasible"], "feasible_rate": summary["overall"]["feasible_rate"],
               "feasible_per_s_planning": summary["overall"]["feasible"] / timing["run_s"],
               "feasible_per_s_wall": summary["overall"]["feasible"] / wall,
               "same_reason_as_1_device": float(same_reason), "same_feasible_as_1_device": float(same_feasible),
               "resume_s": resume_s, "resume_planned": len(record["planned"]),
               "resume_skipped": record["resumed_skipped"] if resumed else None}
        rows.append(row)
        print(json.dumps(row), flush=True)
    base = rows[0]["poses_per_s"] / rows[0]["devices"]
    for row in rows:
        row["scaling_efficiency"] = row["poses_per_s"] / (base * row["devices"])
    lines = ["| devices | objects x poses | wall s | planning s | compile s | poses/s | poses/s per device | "
             "scaling eff. | feasible | feasible/s (planning) | same reason / feasible as 1 device | resume s |",
             "|---" * 12 + "|"]
    for r in rows:
        lines.append(f"| {r['devices']} | {r['objects']} x {r['poses'] // max(r['objects'], 1)} | {r['wall_s']:.1f} | "
                     f"{r['plan_s']:.2f} | {r['compile_s']:.1f} | {r['poses_per_s']:.0f} | {r['poses_per_s_per_device']:.0f} | "
                     f"{r['scaling_efficiency']:.2f} | {100 * r['feasible_rate']:.1f}% | {r['feasible_per_s_planning']:.0f} | "
                     f"{100 * r['same_reason_as_1_device']:.1f}% / {100 * r['same_feasible_as_1_device']:.1f}% | {r['resume_s']:.1f} |")
    table = "\n".join(lines)
    print(table)
    write_results(args.out, "scaleout", {"hand": args.hand, "objects": args.objects, "poses": args.poses, "config": args.config,
                                         "device": device_description(), "local_devices": local}, rows, markdown=table)
    Path(args.out).with_suffix(".md").write_text(f"Device: {device_description()}\n\n{table}\n")


if __name__ == "__main__":
    main()
