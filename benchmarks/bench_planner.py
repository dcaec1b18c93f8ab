"""Time the batched planning loop: microseconds per planning step for batches of palm poses.

For one hand and object, runs ``planner.advance`` (one jitted ``lax.while_loop`` over the vmapped
step) for exactly ``--steps`` iterations (termination disabled by unreachable tolerances, so every
pose steps every iteration) on batches of initial palm poses from the grid, at full matmul
precision. Compile time apart, run time = median of ``--repeats`` calls after a warm-up
(``benchmarks/harness.py``), per loop iteration and per pose-step. Writes JSON to ``--out``.

    python benchmarks/bench_planner.py [--hand dora] [--object teacan] [--batches 1,400,4000] [--steps 200]
        [--repeats 3] [--float64] [--config configs/paper.toml] [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # from a checkout: benchmarks.* importable

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.harness import parse_list, print_row, time_jit, write_results  # noqa: E402
from gpis_jax.pipeline import fit_object  # noqa: E402
from gpis_jax.precision import full_precision  # noqa: E402
from hands.kinematics import load_hand  # noqa: E402
from planners.config import GridConfig, load_config  # noqa: E402
from planners.grid import palm_grid  # noqa: E402
from planners.planner import advance, initial_states, make_problem  # noqa: E402
from planners.sweep import planning_object_points  # noqa: E402

COLUMNS = (("batch", "5d"), ("us_per_iteration", "9.1f"), ("us_per_pose_step", "8.2f"), ("compile_s", "5.1f"))


@full_precision
def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hand", default="dora")
    parser.add_argument("--object", default="teacan")
    parser.add_argument("--batches", default="1,400,4000", help="comma-separated batch sizes")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--float64", action="store_true")
    parser.add_argument("--config", default=None, help="TOML config whose [gpis] and [planner] are timed (default: built-in)")
    parser.add_argument("--out", default="benchmarks/results/planner_cpu.json")
    args = parser.parse_args(argv)
    if args.float64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.float64 if args.float64 else jnp.float32
    config = load_config(args.config)
    # never converge or stall, so that every pose runs every step
    planner = dataclasses.replace(config.planner, position_tol=1e-12, max_steps=10**6, stall_distance=1e-12)
    fitted = fit_object(args.object, config.gpis)
    model = fitted.model.astype(dtype)
    hand = load_hand(args.hand)
    problem = make_problem(hand, model, fitted.samples.points, dtype,
                           object_points=planning_object_points(fitted.source, config))  # as a sweep plans
    rows = []
    for batch in parse_list(args.batches, int):
        side = int(np.ceil(np.sqrt(batch)))
        grid = palm_grid(hand, fitted.samples.points, np.asarray(model.centre), GridConfig(num_azimuth=side, num_polar=side))
        states = initial_states(problem, grid.palm_pos[:batch], grid.palm_rot[:batch], planner)
        timing = time_jit(advance, states, problem, planner, args.steps, static_argnums=(2, 3), repeats=args.repeats)
        _, iterations = timing.output
        assert int(iterations) == args.steps, f"the loop stopped after {int(iterations)} of {args.steps} steps"
        rows.append({"batch": batch, "steps": args.steps, "compile_s": timing.compile_s, "seconds": timing.median_s,
                     "repeats": timing.repeats, "us_per_iteration": 1e6 * timing.median_s / args.steps,
                     "us_per_pose_step": 1e6 * timing.median_s / (args.steps * batch)})
        print_row(rows[-1], COLUMNS)
    settings = {"hand": args.hand, "object": args.object, "dtype": jnp.dtype(dtype).name, "steps": args.steps,
                "config": args.config or "built-in defaults",
                "planner": dataclasses.asdict(planner), "matmul_precision": "highest"}
    write_results(args.out, "planner loop (advance, every pose stepping)", settings, rows)


if __name__ == "__main__":
    main()
