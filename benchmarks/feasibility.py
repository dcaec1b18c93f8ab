"""Feasibility at every level, per hand x object, for the improved planner and the paper's method.

    python -m benchmarks.feasibility [--poses 400] [--hands dora allegro leap] [--objects ...]
        [--config FILE.toml] --out FILE.json

Prints a markdown table (converged / +collision-free / +self-collision-free / +force closure /
feasible, median penetration, mean epsilon of feasible grasps, planning time) and writes the rows.
The joint-space baseline (``planners/baseline.py``) runs on every hand, judged by the same
grasp-level definition: ``baseline`` with the default config (``approach = "search"``: the palm
approaches to contact), ``baseline_fixed`` with ``configs/paper.toml`` (the palm fixed at the grid
pose, as the paper describes it). ``--config`` replaces the defaults of ``improved`` and
``baseline`` (a variant to compare; keys it leaves out keep the defaults).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # from a checkout: benchmarks.* importable

from benchmarks.harness import write_results  # noqa: E402
from planners.config import Config, apply_overrides, load_config  # noqa: E402
from planners.sweep import device_description, run_sweep, write_sweep  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=400)
    parser.add_argument("--hands", nargs="+", default=["dora", "allegro", "leap"])
    parser.add_argument("--objects", nargs="+", default=["teacan", "mustard_bottle", "banana"])
    parser.add_argument("--methods", nargs="+", default=["improved", "paper", "baseline", "baseline_fixed"],
                        choices=["improved", "paper", "baseline", "baseline_fixed"])
    parser.add_argument("--config", help="config file for the improved planner and the baseline (default: the defaults)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--sweep-dir", help="also write every sweep (results.json, grasps.npz, ...) under DIR/<method>_<hand>_<object>, "
                        "e.g. for python -m benchmarks.validation")
    args = parser.parse_args(argv)
    configs = {"improved": apply_overrides(load_config(args.config) if args.config else Config(), poses=args.poses),
               "paper": apply_overrides(load_config(CONFIGS / "paper.toml"), poses=args.poses)}
    rows = []
    print("| method | hand | object | converged | +collision-free | +self-collision-free | +force closure | feasible "
          "| median penetration converged / feasible (mm) | mean epsilon feasible | planning s (+compile) |", flush=True)
    print("|---" * 11 + "|", flush=True)
    for method in args.methods:
        for hand in args.hands:
            for obj in args.objects:
                started = time.perf_counter()
                config = configs[{"baseline": "improved", "baseline_fixed": "paper"}.get(method, method)]
                sweep = run_sweep(hand, obj, config, method="baseline" if method.startswith("baseline") else "attractor",
                                  progress=False)
                s = sweep.summary
                if args.sweep_dir:
                    write_sweep(sweep, Path(args.sweep_dir) / f"{method}_{hand}_{obj}", force=True)
                row = {"method": method, "hand": hand, "object": obj, "wall_s": time.perf_counter() - started,
                       **{k: s[k] for k in ("converged_rate", "collision_free_rate", "self_collision_free_rate",
                                            "force_closure_rate", "feasible_rate", "quality_mean_feasible",
                                            "quality_mean_converged", "penetration_median_converged_m",
                                            "penetration_median_feasible_m", "penetration_source",
                                            "force_closure_share_of_collision_free_converged", "reasons")},
                       "planning_s": s["timing"]["wall_s_plan_without_compile"], "compile_s": s["timing"]["compile_s"]}
                rows.append(row)
                mm = lambda v: "-" if v is None else f"{1e3 * v:.1f}"  # noqa: E731
                print(f"| {method} | {hand} | {obj} | {100 * row['converged_rate']:.1f}% | {100 * row['collision_free_rate']:.1f}% "
                      f"| {100 * row['self_collision_free_rate']:.1f}% | {100 * row['force_closure_rate']:.1f}% "
                      f"| **{100 * row['feasible_rate']:.1f}%** | {mm(row['penetration_median_converged_m'])} / "
                      f"{mm(row['penetration_median_feasible_m'])} | {row['quality_mean_feasible']:.4f} "
                      f"| {row['planning_s']:.1f} (+{row['compile_s']:.1f}) |", flush=True)
    print(f"device: {device_description()}")
    write_results(args.out, "feasibility per level (run_sweep)", {"poses": args.poses, "hands": args.hands,
                  "objects": args.objects, "methods": args.methods, "config": args.config}, rows)


if __name__ == "__main__":
    main()
