"""Time the batched planning loop: microseconds per planning step for batches of palm poses.

For one hand and object, runs ``planner.advance`` (one jitted ``lax.while_loop`` over the vmapped
step) for exactly ``--steps`` iterations (termination disabled by an unreachable tolerance, so every
pose steps every iteration) on batches of initial palm poses, after compilation, and reports the
median time per loop iteration and per pose-step. Writes JSON to ``--out``.

    python benchmarks/bench_planner.py [--hand dora] [--object teacan] [--batches 1,400,4000] [--steps 200]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from hands.kinematics import load_hand  # noqa: E402
from planners.config import Config, GridConfig  # noqa: E402
from planners.grid import palm_grid  # noqa: E402
from planners.planner import advance, initial_states, make_problem  # noqa: E402
from planners.sweep import device_description, prepare_object  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hand", default="dora")
    parser.add_argument("--object", default="teacan")
    parser.add_argument("--batches", default="1,400,4000")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--float64", action="store_true")
    parser.add_argument("--out", default="benchmarks/results/planner_cpu.json")
    args = parser.parse_args(argv)
    if args.float64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.float64 if args.float64 else jnp.float32
    config = Config()
    # never converge or stall, so that every pose runs every step
    planner = dataclasses.replace(config.planner, position_tol=1e-12, max_steps=10**6, stall_distance=1e-12)
    model, _, samples, _ = prepare_object(args.object, config, dtype=dtype)
    hand = load_hand(args.hand)
    problem = make_problem(hand, model, samples.points, dtype)
    step = jax.jit(advance, static_argnums=(2, 3))
    rows = []
    for batch in [int(b) for b in args.batches.split(",")]:
        side = int(np.ceil(np.sqrt(batch)))
        grid = palm_grid(hand, samples.points, np.asarray(model.centre), GridConfig(num_azimuth=side, num_polar=side))
        states = initial_states(problem, grid.palm_pos[:batch], grid.palm_rot[:batch], planner)
        started = time.perf_counter()
        compiled = step.lower(states, problem, planner, args.steps).compile()
        compile_s = time.perf_counter() - started
        jax.block_until_ready(compiled(states, problem))
        times = []
        for _ in range(args.repeats):
            started = time.perf_counter()
            out, iterations = compiled(states, problem)
            jax.block_until_ready(out)
            times.append(time.perf_counter() - started)
        assert int(iterations) == args.steps
        seconds = statistics.median(times)
        rows.append({"batch": batch, "steps": args.steps, "compile_s": compile_s, "seconds": seconds,
                     "us_per_iteration": 1e6 * seconds / args.steps, "us_per_pose_step": 1e6 * seconds / (args.steps * batch)})
        print(f"{args.hand} x {args.object} batch {batch:5d}: {rows[-1]['us_per_iteration']:9.1f} us/iteration, "
              f"{rows[-1]['us_per_pose_step']:8.2f} us/pose-step (compile {compile_s:.1f} s)", flush=True)
    payload = {"benchmark": "planner loop", "hand": args.hand, "object": args.object, "dtype": jnp.dtype(dtype).name,
               "device": device_description(), "machine": platform.processor() or platform.machine(),
               "jax": jax.__version__, "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(payload, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    with jax.default_matmul_precision("highest"):  # as the planner's entry points do (TF32 off on GPUs)
        main()
