"""Which attempt's grasp a grid point keeps (``[grid] keep``): both rules on the same plans.

    python -m benchmarks.keep_rule [--poses 400] [--hands dora allegro leap] [--objects ...]
        [--config FILE.toml] [--sweep-dir DIR] --out FILE.json

Plans every attempt of every grid point once (``retry = "all"``), judges them, and keeps one grasp per
point by each rule (``planners.result.best_attempts``): ``converged`` (a feasible attempt whose plan
converged, of the largest epsilon, else a feasible one) and ``quality`` (the feasible attempt of the
largest epsilon). The feasible set is the same under both; what changes is the grasp a user gets: its
penetration, its epsilon, whether its plan converged. Also reports, over every feasible ATTEMPT (not
only the kept ones), the median penetration of the converged and of the unconverged ones.
Prints a markdown table and writes the rows; ``--sweep-dir DIR`` also writes each rule's sweep
(``results.json``, ``grasps.npz``, ...) under ``DIR/<rule>_<hand>_<object>``, e.g. for
``python -m benchmarks.validation`` (physics of the grasps each rule keeps).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # from a checkout: benchmarks.* importable

from benchmarks.harness import write_results  # noqa: E402
from planners.attempts import plan_attempts  # noqa: E402
from planners.config import KEEP_RULES, Config, apply_overrides, load_config  # noqa: E402
from planners.sweep import device_description, finish_sweep, judge, prepare_sweep, write_sweep  # noqa: E402

SUMMARY_KEYS = ("feasible_rate", "converged_rate", "quality_mean_feasible", "penetration_median_feasible_m",
                "force_closure_share_of_collision_free_converged")


def _median_mm(values) -> float | None:
    return None if values.size == 0 else float(1e3 * np.median(values))


def compare(hand: str, obj: str, config: Config, sweep_dir: Path | None = None) -> dict:
    """One (hand, object): every attempt planned once, kept by each rule (module docstring)."""
    config = config.replace(grid=dataclasses.replace(config.grid, retry="all"))
    started = time.perf_counter()
    prepared = prepare_sweep(hand, obj, config)
    ((result, planned),), timing = plan_attempts(
        [prepared.problem], [prepared.starts], [len(prepared.grid.palm_pos)],
        lambda k, states: judge(prepared, states, config), config)
    feasible, converged = np.asarray(result.feasible, bool), np.asarray(result.converged, bool)
    penetration = np.asarray(result.penetration)
    row = {"hand": hand, "object": obj, "rows": int(feasible.size), "plan_wall_s": time.perf_counter() - started,
           "attempts_feasible": int(feasible.sum()), "attempts_feasible_converged": int((feasible & converged).sum()),
           "attempt_penetration_median_feasible_converged_mm": _median_mm(penetration[feasible & converged]),
           "attempt_penetration_median_feasible_unconverged_mm": _median_mm(penetration[feasible & ~converged])}
    for keep in KEEP_RULES:
        rule = config.replace(grid=dataclasses.replace(config.grid, keep=keep))
        sweep = finish_sweep(prepared, result, timing, rule, method="attractor", object_spec=obj, planned=planned)
        if sweep_dir is not None:
            write_sweep(sweep, sweep_dir / f"{keep}_{hand}_{obj}", force=True)
        row[keep] = {key: sweep.summary[key] for key in SUMMARY_KEYS}
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=400)
    parser.add_argument("--hands", nargs="+", default=["dora", "allegro", "leap"])
    parser.add_argument("--objects", nargs="+", default=["teacan", "mustard_bottle", "banana"])
    parser.add_argument("--attempts", type=int, help="[grid] attempts (default: the config's)")
    parser.add_argument("--config", help="config file (default: the defaults)")
    parser.add_argument("--sweep-dir", type=Path, help="also write each rule's sweep under DIR/<rule>_<hand>_<object>")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    config = apply_overrides(load_config(args.config) if args.config else Config(), poses=args.poses,
                             attempts=args.attempts)
    mm = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    print("| hand | object | feasible | converged (quality / converged rule) | median penetration of feasible, mm "
          "| mean epsilon of feasible | feasible attempts: converged / all, their median penetration mm |", flush=True)
    print("|---" * 7 + "|", flush=True)
    rows = []
    for hand in args.hands:
        for obj in args.objects:
            row = compare(hand, obj, config, args.sweep_dir)
            rows.append(row)
            q, c = row["quality"], row["converged"]
            pq, pc = q["penetration_median_feasible_m"], c["penetration_median_feasible_m"]
            print(f"| {hand} | {obj} | {100 * c['feasible_rate']:.1f}% | {100 * q['converged_rate']:.1f} / "
                  f"{100 * c['converged_rate']:.1f}% | {mm(pq and 1e3 * pq)} / {mm(pc and 1e3 * pc)} "
                  f"| {q['quality_mean_feasible']:.3f} / {c['quality_mean_feasible']:.3f} "
                  f"| {row['attempts_feasible_converged']} / {row['attempts_feasible']}: "
                  f"{mm(row['attempt_penetration_median_feasible_converged_mm'])} / "
                  f"{mm(row['attempt_penetration_median_feasible_unconverged_mm'])} (unconverged) |", flush=True)
    print(f"device: {device_description()}")
    write_results(args.out, "attempt keep rule (converged vs quality)", {"poses": args.poses, "hands": args.hands,
                  "objects": args.objects, "attempts": config.grid.attempts, "config": args.config}, rows)


if __name__ == "__main__":
    main()
