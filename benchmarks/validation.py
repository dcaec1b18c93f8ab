"""Physics validation throughput and held rates per hand x object (issue 10).

    python -m benchmarks.validation --sweeps DIR [DIR ...] [--backends rollout,loop,mjx] [--squeeze both]
        [--batch N] --out FILE.json

For each sweep directory (``gpis-grasp sweep --out DIR``) validates its feasible-or-converged grasps
(the ``[validation]`` defaults) and reports, per back end, grasps validated per second (simulation
only, and with scene building) and simulated steps per second; per squeeze (``field``: the defaults,
the paper's 4 degrees plus a 1 cm push of each fingertip; ``paper``: the 4 degrees alone) the held
rates in test A (lift) and test B (six-direction push) among the feasible and among the converged
grasps. The method column says whether the sweep ran the improved planner or the paper's
(``configs/paper.toml``: the clearance gains are 0). ``agreement``: the share of grasps whose
outcome equals the first back end's (the C back ends agree exactly; MJX approximately). Prints a
markdown table, writes the rows.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # from a checkout: benchmarks.* importable

from benchmarks.harness import parse_list, write_results  # noqa: E402
from planners.config import ValidationConfig  # noqa: E402
from planners.validate import validate_sweep  # noqa: E402

SQUEEZES = {"field": {}, "paper": {"squeeze_distance": 0.0}}


def _method(summary: dict) -> str:
    if summary.get("method") == "baseline":
        return "baseline"
    planner = summary.get("config", {}).get("planner", {})
    return "paper" if planner.get("collision_gain", 1.0) == 0 and planner.get("self_collision_gain", 1.0) == 0 else "improved"


def _percent(value) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweeps", nargs="+", required=True, help="sweep directories")
    parser.add_argument("--backends", default="rollout,loop", help="comma-separated: rollout, loop, mjx (timing)")
    parser.add_argument("--batch", type=int, default=None, help="grasps simulated together (default: the config's)")
    parser.add_argument("--squeeze", default="field,paper", help="comma-separated squeezes: field (default config), paper")
    parser.add_argument("--limit", type=int, default=None, help="validate at most this many grasps per sweep, spread evenly over its poses")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    backends, squeezes = parse_list(args.backends), parse_list(args.squeeze)
    rows = []
    print("| method | hand | object | squeeze | back end | validated (feasible / converged) | held A / B among feasible "
          "| held A / B among converged | grasps/s (sim) | grasps/s (total) | steps/s | agreement |", flush=True)
    print("|---" * 12 + "|", flush=True)
    batch = {} if args.batch is None else {"batch": args.batch}
    settings = {"sweeps": args.sweeps, "backends": backends, "squeezes": squeezes, "limit": args.limit,
                "config": dataclasses.asdict(ValidationConfig())}

    def save(partial: bool):
        write_results(args.out, "validation", settings, rows, partial=partial)

    for number, folder in enumerate(args.sweeps, start=1):
        summary = json.loads((Path(folder) / "results.json").read_text())
        first_outcome = None
        for squeeze in squeezes:
            for k, backend in enumerate(backends):
                if squeeze != squeezes[0] and k > 0:
                    continue  # the other back ends only for timing, on the first squeeze
                config = dataclasses.replace(ValidationConfig(), backend=backend, **SQUEEZES[squeeze], **batch)
                run = validate_sweep(folder, config, limit=args.limit)
                document, outcome = run.document, run.arrays["outcome"]
                if k == 0:
                    first_outcome = outcome
                feasible, converged = document["by_group"]["feasible"], document["by_group"]["converged"]
                timing = document["timing"]
                row = {
                    "sweep": str(folder), "method": _method(summary), "hand": document["hand"]["name"],
                    "object": document["object"]["name"], "squeeze": squeeze, "backend": backend,
                    "threads": timing["threads"], "validated": document["validated"],
                    "feasible": feasible["validated"], "converged": converged["validated"],
                    "held_lift_feasible": feasible["held_lift_rate"], "held_push_feasible": feasible["held_push_rate"],
                    "held_feasible": feasible["held_rate"],
                    "held_lift_converged": converged["held_lift_rate"], "held_push_converged": converged["held_push_rate"],
                    "held_converged": converged["held_rate"], "outcomes": document["by_group"]["validated"]["outcomes"],
                    "grasps_per_s_simulation": timing["grasps_per_s"],
                    "grasps_per_s_total": document["validated"] / timing["wall_s_total"],
                    "steps_per_s": timing["steps_per_s"], "wall_s": timing["wall_s"],
                    "wall_s_total": timing["wall_s_total"], "collision_geometry": document["scene"]["collision_geometry"],
                    "object_pieces": document["scene"]["object_pieces"],
                    "agreement": float(np.mean(outcome == first_outcome)) if len(outcome) else None,
                }
                rows.append(row)
                print(f"| {row['method']} | {row['hand']} | {row['object']} | {squeeze} | {backend} ({row['threads']}) "
                      f"| {row['validated']} ({row['feasible']} / {row['converged']}) "
                      f"| {_percent(row['held_lift_feasible'])} / {_percent(row['held_push_feasible'])} "
                      f"| {_percent(row['held_lift_converged'])} / {_percent(row['held_push_converged'])} "
                      f"| {row['grasps_per_s_simulation']:.2f} | {row['grasps_per_s_total']:.2f} "
                      f"| {row['steps_per_s']:.0f} | {_percent(row['agreement'])} |", flush=True)
        save(partial=number < len(args.sweeps))  # after every sweep: a run cut short keeps what it measured


if __name__ == "__main__":
    main()
