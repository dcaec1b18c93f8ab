"""Time to result, in one command: per hand x object x batch, what a user of ``gpis-grasp sweep`` waits for.

    python -m benchmarks.run [--hands dora,allegro] [--objects teacan] [--batches 1,400] [--max-steps N]
        [--out-dir benchmarks/results] [--suffix -400]

For each case two fresh processes run the real command line (``planners.cli.main(["sweep", ...])``)
on one new, empty persistent compilation cache (``JAX_COMPILATION_CACHE_DIR``): the first is the
**cold** process (everything compiles), the second the **warm-cache** process (programs load from
the cache). Reported per case, each from the warm process unless named cold:

- ``cold_wall_s`` / ``warm_wall_s``: the whole process, interpreter start to exit (s);
- ``plan_s``: the planning loop without compilation (``results.json`` ``wall_s_plan_without_compile``);
- ``plan_compile_s``: the planner's own compile time (``results.json`` ``compile_s``) and
  ``backend_compile_s`` / ``compiles``: all XLA compilations of the process (JAX monitoring events;
  with a warm cache these are mostly cache loads);
- ``us_per_pose_step``: planning time per loop iteration per pose, ``plan_s / (iterations * batch)``
  (for batch 1: one pose's cost per step, comparable to the paper's 62.124 us);
- ``feasible``, ``feasible_per_s``: feasible grasps per second of the warm process's wall time.

Batches 4,000 and 40,000 are for GPUs (``--batches 1,400,4000,40000``). Writes
``<out-dir>/<device>-<date><suffix>.json`` (``benchmarks.harness.write_results``) and the same name ``.md``
(a markdown table, also printed). Product code never imports this module.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

COLUMNS = (("hand", "hand"), ("object", "object"), ("batch", "batch"), ("cold_wall_s", "cold process s"),
           ("warm_wall_s", "warm-cache process s"), ("plan_s", "planning s"), ("plan_compile_s", "plan compile s (cold / warm)"),
           ("backend_compile_s", "XLA compile s, all (cold / warm)"), ("us_per_pose_step", "us / pose-step"),
           ("feasible", "feasible"), ("feasible_per_s", "feasible / s (warm process)"))


def child(argv) -> None:
    """Inside a measured process: run the CLI's sweep, then write the compile counts to ``argv[0]``."""
    import jax

    events = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, seconds, **_: events.append(seconds) if name == "/jax/core/compile/backend_compile_duration" else None)
    from planners.cli import main

    code = main(argv[1:])
    Path(argv[0]).write_text(json.dumps({"rc": code, "compiles": len(events), "backend_compile_s": sum(events)}))


def measured_process(sweep_args, cache_dir: str, work: Path, label: str) -> dict:
    """One fresh process of ``gpis-grasp sweep`` on ``cache_dir``: wall time, results.json, compile counts."""
    out = work / label
    counts = work / f"{label}.json"
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache_dir)
    env.pop("GPIS_GRASP_NO_CACHE", None)
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "benchmarks.run", "--child", str(counts), "sweep", *sweep_args,
                    "--out", str(out), "--quiet", "--force"], cwd=ROOT, env=env, check=True)
    wall = time.perf_counter() - started
    return {"wall_s": wall, "results": json.loads((out / "results.json").read_text()), **json.loads(counts.read_text())}


def run_case(hand: str, obj: str, batch: int, max_steps, work: Path) -> dict:
    sweep_args = ["--hand", hand, "--object", obj, "--poses", str(batch)]
    if max_steps:
        sweep_args += ["--max-steps", str(max_steps)]
    cache = tempfile.mkdtemp(prefix="jax-cache-", dir=work)
    cold = measured_process(sweep_args, cache, work, f"{hand}-{obj}-{batch}-cold")
    warm = measured_process(sweep_args, cache, work, f"{hand}-{obj}-{batch}-warm")
    timing = warm["results"]["timing"]
    iterations = max(timing["loop_iterations"], 1)
    return {
        "hand": hand, "object": obj, "batch": batch, "max_steps": warm["results"]["config"]["planner"]["max_steps"],
        "cold_wall_s": cold["wall_s"], "warm_wall_s": warm["wall_s"],
        "plan_s": timing["wall_s_plan_without_compile"], "plan_s_cold": cold["results"]["timing"]["wall_s_plan_without_compile"],
        "plan_compile_s_cold": cold["results"]["timing"]["compile_s"], "plan_compile_s_warm": timing["compile_s"],
        "backend_compile_s_cold": cold["backend_compile_s"], "backend_compile_s_warm": warm["backend_compile_s"],
        "compiles_cold": cold["compiles"], "compiles_warm": warm["compiles"],
        "iterations": timing["loop_iterations"],
        "us_per_pose_step": timing["wall_s_plan_without_compile"] * 1e6 / (iterations * batch),
        "feasible": warm["results"]["feasible"], "converged": warm["results"]["converged"],
        "feasible_per_s": warm["results"]["feasible"] / warm["wall_s"],
        "reasons": warm["results"]["reasons"],
    }


def markdown(rows, device: str) -> str:
    def cell(row, key):
        if key in ("plan_compile_s", "backend_compile_s"):
            return f"{row[key + '_cold']:.1f} / {row[key + '_warm']:.1f}"
        value = row[key]
        return f"{value:.1f}" if isinstance(value, float) else str(value)

    lines = [f"Device: {device}", "", "| " + " | ".join(title for _, title in COLUMNS) + " |",
             "|" + " --- |" * len(COLUMNS)]
    lines += ["| " + " | ".join(cell(row, key) for key, _ in COLUMNS) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return child(argv[1:])
    from benchmarks.harness import environment, parse_list, write_results
    from gpis_jax import files

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hands", default="dora,allegro")
    parser.add_argument("--objects", default="teacan")
    parser.add_argument("--batches", default="1,400", help="poses per sweep, perfect squares (4000/40000: GPU)")
    parser.add_argument("--max-steps", type=int, default=None, help="override [planner] max_steps (default: config)")
    parser.add_argument("--out-dir", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--suffix", default="", help="appended to the file names, e.g. -400 (default none)")
    args = parser.parse_args(argv)
    import jax

    device = re.sub(r"[^a-z0-9]+", "-", getattr(jax.devices()[0], "device_kind", jax.default_backend()).lower()).strip("-")
    stem = f"{device}-{datetime.date.today().isoformat()}{args.suffix}"
    rows = []
    with tempfile.TemporaryDirectory(prefix="gpis-bench-") as work:
        for hand in parse_list(args.hands):
            for obj in parse_list(args.objects):
                for batch in parse_list(args.batches, int):
                    rows.append(run_case(hand, obj, batch, args.max_steps, Path(work)))
                    print({k: (round(v, 2) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
    settings = {"hands": args.hands, "objects": args.objects, "batches": args.batches, "max_steps": args.max_steps,
                "command": "gpis-grasp sweep --quiet (planners.cli.main), float32, default config"}
    out = Path(args.out_dir)
    write_results(out / f"{stem}.json", "time to result (cold / warm-cache sweep processes)", settings, rows)
    table = markdown(rows, environment()["device"])
    files.write_all(out, {f"{stem}.md": table.encode()})
    print(table)


if __name__ == "__main__":
    main()
