"""Time to result, in one command: per hand x object x batch, what a user of ``gpis-grasp sweep`` waits for.

    python -m benchmarks.run [--hands dora,allegro] [--objects teacan] [--batches 1,400] [--max-steps N] [--config FILE]
        [--out-dir benchmarks/results] [--suffix -400] [--race | --race-only] [--race-steps 100]
        [--race-batch 400] [--race-repeats 5]

For each case two fresh processes run the real command line (``planners.cli.main(["sweep", ...])``)
on one new, empty persistent compilation cache (``JAX_COMPILATION_CACHE_DIR``; the program cache,
``planners.program_cache``, lives beside it, so it starts empty too): the first is the
**cold** process (everything compiles), the second the **warm-cache** process (programs load from
the cache). Reported per case, each from the warm process unless named cold:

- ``cold_wall_s`` / ``warm_wall_s``: the whole process, interpreter start to exit (s);
- ``plan_s``: the planning loop without compilation (``results.json`` ``wall_s_plan_without_compile``);
- ``plan_compile_s``: the planner's own compile time (``results.json`` ``compile_s``) and
  ``backend_compile_s`` / ``compiles``: all XLA compilations of the process (JAX monitoring events;
  with a warm cache these are mostly cache loads);
- ``us_per_pose_step``: planning time per loop iteration per pose, ``plan_s / (iterations * batch)``
  (for batch 1: one pose's cost per step, comparable to the paper's 62.124 us);
- ``feasible``, ``feasible_per_s``: feasible grasps per second of the warm process's wall time;
- ``plans_per_s_planning``: poses planned per second of planning loop (``batch / plan_s``);
- ``peak_device_mib``: the device allocator's peak in the warm process (GPU; none on CPU).

Batches 4,000 and 40,000 are for GPUs (``--batches 1,400,4000,40000``).

The race (``--race``: after the sweeps; ``--race-only``: instead of them), per hand x object in one
fresh process (float64 enabled, paper config ``planners.config.paper_method``, termination off as in
``bench_planner.py`` so that every pose steps every iteration): the NumPy float64 reference of one
plan (``benchmarks/numpy_reference.py``, MuJoCo C kinematics, no JAX) against the JAX planning loop
(``planners.planner.advance``, compiled apart) from the same paper-grid start, ``--race-steps`` steps,
in float32 and float64, for one pose and amortised over ``--race-batch`` poses of the paper's grid.
After one warm-up run of each, ``--race-repeats`` interleaved rounds time every entry once (so that
other load on a shared machine falls on all of them alike); each entry is the median over the rounds.
Reported per row: microseconds per pose-step of each, and the ratios ``numpy / jax`` (the speed-up
of the JAX planner over the reference per pose-step).

Writes ``<out-dir>/<device>-<date><suffix>.json`` (``benchmarks.harness.write_results``; the race rows
under ``"race"``) and the same name ``.md`` (markdown tables, also printed). Product code never imports
this module.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import statistics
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
           ("feasible", "feasible"), ("feasible_per_s", "feasible / s (warm process)"),
           ("plans_per_s_planning", "plans / s (planning only)"), ("peak_device_mib", "peak device MiB"))
RACE_DTYPES = ("float32", "float64")


def race_columns(batch: int):
    """(key, title) of the race table: the reference, then per dtype JAX at 1 and ``batch`` poses and the ratios."""
    columns = [("hand", "hand"), ("object", "object"), ("steps", "steps"), ("numpy_us", "NumPy f64 us / pose-step")]
    for dtype in RACE_DTYPES:
        short = dtype.replace("float", "f")
        columns += [(f"jax_{short}_1_us", f"JAX {short} 1 pose us"),
                    (f"ratio_{short}_1", f"NumPy / JAX {short} 1 pose"),
                    (f"jax_{short}_batch_us", f"JAX {short} {batch} poses us (amortised)"),
                    (f"ratio_{short}_batch", f"NumPy / JAX {short} {batch} poses")]
    return tuple(columns)


def child(argv) -> None:
    """Inside a measured process: run the CLI's sweep, then write the compile counts to ``argv[0]``."""
    import jax

    events = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, seconds, **_: events.append(seconds) if name == "/jax/core/compile/backend_compile_duration" else None)
    from planners.cli import main

    code = main(argv[1:])
    stats = None
    try:
        stats = jax.local_devices()[0].memory_stats()
    except Exception:  # noqa: BLE001 - CPU devices do not report
        stats = None
    peak = None if not stats else stats.get("peak_bytes_in_use")
    Path(argv[0]).write_text(json.dumps({"rc": code, "compiles": len(events), "backend_compile_s": sum(events),
                                         "peak_device_bytes": peak}))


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


def run_case(hand: str, obj: str, batch: int, max_steps, work: Path, config: str | None = None) -> dict:
    sweep_args = (["--config", config] if config else []) + ["--hand", hand, "--object", obj, "--poses", str(batch)]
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
        "peak_device_mib": None if warm.get("peak_device_bytes") is None else warm["peak_device_bytes"] / 2**20,
        "plans_per_s_planning": batch / max(timing["wall_s_plan_without_compile"], 1e-9),
    }


def race_child(argv) -> None:
    """Inside the race process: ``argv = [out.json, hand, object, steps, batch, repeats]``."""
    out, hand_name, object_name, steps, batch, repeats = argv[0], argv[1], argv[2], *map(int, argv[3:6])
    import dataclasses

    import jax

    jax.config.update("jax_enable_x64", True)  # before anything is built: the reference reads float64 arrays
    import jax.numpy as jnp
    import numpy as np

    from benchmarks import numpy_reference as reference
    from benchmarks.harness import compile_timed, run_timed
    from gpis_jax.pipeline import fit_object
    from hands.kinematics import load_hand
    from planners.config import Config, paper_method
    from planners.grid import palm_grid
    from planners.planner import advance, initial_states, make_problem

    config = paper_method(Config())
    # termination off (as bench_planner.py): every pose steps every iteration, in both programs
    planner = dataclasses.replace(config.planner, position_tol=1e-12, stall_distance=1e-12, max_steps=10**6)
    fitted = fit_object(object_name, config.gpis)
    hand = load_hand(hand_name)
    side = int(np.ceil(np.sqrt(batch)))
    grid = palm_grid(hand, fitted.samples.points, np.asarray(fitted.model.centre),
                     dataclasses.replace(config.grid, num_azimuth=side, num_polar=side))
    palm_pos, palm_rot = grid.palm_pos[:batch], grid.palm_rot[:batch]
    one = batch // 2  # the single pose: from the middle of the grid (the palm beside the object, not at a pole)
    ref_problem = reference.reference_problem(hand, fitted.model, fitted.samples.points)
    row = {"hand": hand_name, "object": object_name, "steps": steps, "batch": batch, "single_pose_index": one,
           "repeats": repeats}
    programs = {}  # (short dtype, "1" | "batch") -> (compiled, args, poses)
    with jax.default_matmul_precision("highest"):
        for dtype in RACE_DTYPES:
            short = dtype.replace("float", "f")
            problem = make_problem(hand, fitted.model, fitted.samples.points, getattr(jnp, dtype))
            for label, rows in (("1", slice(one, one + 1)), ("batch", slice(0, batch))):
                states = initial_states(problem, palm_pos[rows], palm_rot[rows], planner)
                compiled, row[f"jax_{short}_{label}_compile_s"] = compile_timed(
                    advance, states, problem, planner, steps, static_argnums=(3,))
                ran = int(jax.block_until_ready(compiled(states, problem, planner))[1])  # the warm-up run
                assert ran == steps, f"the JAX loop stopped after {ran} of {steps} steps"
                programs[short, label] = (compiled, (states, problem, planner), int(states.done.shape[0]))
    # interleaved rounds (each: the reference once, every JAX program once), so that the other load on a
    # shared machine drifts into all of them alike; the median of each over the rounds
    times = {"numpy": [], **{key: [] for key in programs}}
    for _ in range(repeats):
        timing = reference.time_reference(ref_problem, palm_pos[one], palm_rot[one], planner, steps, repeats=1)
        times["numpy"].append(timing["us_per_pose_step"])
        row["numpy_steps_run"] = timing["steps_run"]
        for key, (compiled, args, poses) in programs.items():
            seconds, _, _ = run_timed(compiled, *args, repeats=1, warmup=0)
            times[key].append(1e6 * seconds / (steps * poses))
    row["numpy_us"] = statistics.median(times["numpy"])
    for (short, label), _ in programs.items():
        row[f"jax_{short}_{label}_us"] = statistics.median(times[short, label])
        row[f"ratio_{short}_{label}"] = row["numpy_us"] / row[f"jax_{short}_{label}_us"]
    row["rounds_us"] = {"numpy": times["numpy"],
                        **{f"jax_{short}_{label}": times[short, label] for short, label in programs}}
    Path(out).write_text(json.dumps(row))


def run_race(hand: str, obj: str, steps: int, batch: int, repeats: int, work: Path) -> dict:
    """One fresh process racing the NumPy reference against the JAX loop (:func:`race_child`)."""
    out = work / f"race-{hand}-{obj}.json"
    subprocess.run([sys.executable, "-m", "benchmarks.run", "--race-child", str(out), hand, obj, str(steps), str(batch),
                    str(repeats)], cwd=ROOT, check=True)
    return json.loads(out.read_text())


def race_markdown(rows, batch: int) -> str:
    columns = race_columns(batch)
    lines = ["NumPy reference vs JAX planner, us per pose-step (paper config, termination off; "
             "ratio = NumPy / JAX)", "",
             "| " + " | ".join(title for _, title in columns) + " |", "|" + " --- |" * len(columns)]
    for row in rows:
        cells = [f"{row[key]:.2f}x" if key.startswith("ratio") else f"{row[key]:.1f}" if isinstance(row[key], float)
                 else str(row[key]) for key, _ in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown(rows, device: str) -> str:
    def cell(row, key):
        if key in ("plan_compile_s", "backend_compile_s"):
            return f"{row[key + '_cold']:.1f} / {row[key + '_warm']:.1f}"
        value = row[key]
        return "-" if value is None else f"{value:.1f}" if isinstance(value, float) else str(value)

    lines = [f"Device: {device}", "", "| " + " | ".join(title for _, title in COLUMNS) + " |",
             "|" + " --- |" * len(COLUMNS)]
    lines += ["| " + " | ".join(cell(row, key) for key, _ in COLUMNS) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return child(argv[1:])
    if argv[:1] == ["--race-child"]:
        return race_child(argv[1:])
    from benchmarks.harness import environment, parse_list, write_results
    from gpis_jax import files

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hands", default="dora,allegro")
    parser.add_argument("--objects", default="teacan")
    parser.add_argument("--batches", default="1,400", help="poses per sweep, perfect squares (4000/40000: GPU)")
    parser.add_argument("--max-steps", type=int, default=None, help="override [planner] max_steps (default: config)")
    parser.add_argument("--config", default=None, help="config of every sweep (a TOML file or shipped name; default: the defaults)")
    parser.add_argument("--out-dir", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--suffix", default="", help="appended to the file names, e.g. -400 (default none)")
    race = parser.add_mutually_exclusive_group()
    race.add_argument("--race", action="store_true", help="also race the NumPy reference against the JAX planner")
    race.add_argument("--race-only", action="store_true", help="only the race, no sweeps")
    parser.add_argument("--race-steps", type=int, default=100, help="planning steps per timed race run (default 100)")
    parser.add_argument("--race-batch", type=int, default=400, help="poses of the amortised JAX race row (default 400)")
    parser.add_argument("--race-repeats", type=int, default=5,
                        help="interleaved timed rounds of the race, median (default 5)")
    args = parser.parse_args(argv)
    if min(args.race_steps, args.race_batch, args.race_repeats) < 1:
        parser.error("--race-steps, --race-batch and --race-repeats must be >= 1")
    import jax

    device = re.sub(r"[^a-z0-9]+", "-", getattr(jax.devices()[0], "device_kind", jax.default_backend()).lower()).strip("-")
    stem = f"{device}-{datetime.date.today().isoformat()}{args.suffix}"
    rows, races = [], []
    with tempfile.TemporaryDirectory(prefix="gpis-bench-") as work:
        for hand in parse_list(args.hands):
            for obj in parse_list(args.objects):
                for batch in ([] if args.race_only else parse_list(args.batches, int)):
                    rows.append(run_case(hand, obj, batch, args.max_steps, Path(work), args.config))
                    print({k: (round(v, 2) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
                if args.race or args.race_only:
                    races.append(run_race(hand, obj, args.race_steps, args.race_batch, args.race_repeats, Path(work)))
                    summary = {k: v for k, v in races[-1].items() if k != "rounds_us"}
                    print({k: (round(v, 2) if isinstance(v, float) else v) for k, v in summary.items()}, flush=True)
    settings = {"hands": args.hands, "objects": args.objects, "batches": None if args.race_only else args.batches,
                "max_steps": args.max_steps, "config": args.config,
                "command": f"gpis-grasp sweep --quiet (planners.cli.main), float32, {args.config or 'default'} config"}
    extra = {}
    if races:
        settings.update(race_steps=args.race_steps, race_batch=args.race_batch, race_repeats=args.race_repeats)
        extra["race"] = races
        extra["race_method"] = ("benchmarks/numpy_reference.py (NumPy float64, MuJoCo C) vs planners.planner.advance "
                                "(jit, compile excluded), paper config with termination off, same paper-grid start; "
                                "ratio = NumPy us / JAX us per pose-step")
    out = Path(args.out_dir)
    name = "time to result (cold / warm-cache sweep processes)" if not args.race_only else "NumPy reference race"
    if rows and races:
        name += " + NumPy reference race"
    write_results(out / f"{stem}.json", name, settings, rows, **extra)
    device = environment()["device"]
    table = markdown(rows, device) if rows else f"Device: {device}\n"
    if races:
        table += "\n" + race_markdown(races, args.race_batch)
    files.write_all(out, {f"{stem}.md": table.encode()})
    print(table)


if __name__ == "__main__":
    main()
