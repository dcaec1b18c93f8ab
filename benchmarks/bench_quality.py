"""Time the grasp-quality metric: ``epsilon_jax`` batched with vmap vs ``epsilon_qhull`` per grasp.

Grasps: :func:`benchmarks.grasps.random_grasps` (contacts on random spheres/ellipsoids, about half
in force closure). ``jit(vmap(epsilon_jax))`` is compiled once per batch size (compile time
reported apart) and timed by the median of ``--repeats`` calls after a warm-up
(``benchmarks/harness.py``). ``epsilon_qhull`` is timed per grasp (median) over ``--qhull-grasps``
grasps, and the JAX values of the same grasps are compared with it (max abs / rel error, false and
missed closures). Writes JSON to ``--out`` and prints one line per row.

    python benchmarks/bench_quality.py [--out benchmarks/results/quality_cpu.json] [--contacts 4]
        [--batches 1,400,4000] [--repeats 5] [--qhull-grasps 200] [--dtype float64] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # from a checkout: benchmarks.* importable

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.grasps import random_grasps  # noqa: E402
from benchmarks.harness import parse_list, print_row, time_each, time_jit, write_results  # noqa: E402
from planners.quality import (  # noqa: E402
    DEFAULT_MU,
    DEFAULT_NUM_DIRECTIONS,
    DEFAULT_NUM_EDGES,
    DEFAULT_NUM_PIVOTS,
    DEFAULT_NUM_STARTS,
    epsilon_jax,
    epsilon_qhull,
    make_directions,
)

COLUMNS = (("method", "28s"), ("batch", "6d"), ("compile_s", "8.2f"), ("median_s", "10.5f"), ("per_grasp_us", "10.1f"))


def accuracy(values, reference) -> dict:
    """How the JAX epsilons (G,) compare with Qhull's (G,)."""
    closure = reference > 0
    error = values - reference
    return {
        "grasps": int(len(reference)),
        "force_closure_fraction": float(closure.mean()),
        "max_abs_error": float(np.max(np.abs(error))),
        "max_rel_error": float(np.max(np.abs(error[closure]) / reference[closure])) if closure.any() else 0.0,
        "min_signed_error": float(np.min(error)),
        "false_closure": int(np.sum(~closure & (values > 0))),
        "missed_closure": int(np.sum(closure & (values == 0))),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/quality_cpu.json")
    parser.add_argument("--contacts", type=int, default=4)
    parser.add_argument("--batches", default="1,400,4000", help="comma-separated batch sizes")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--qhull-grasps", type=int, default=200)
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    dtype = np.dtype(args.dtype)
    batches = parse_list(args.batches, int)

    directions = jnp.asarray(make_directions(DEFAULT_NUM_DIRECTIONS, seed=0), dtype)
    batched = jax.vmap(lambda p, n, c, s: epsilon_jax(p, n, c, s, directions=directions))
    grasps = [a.astype(dtype) for a in random_grasps(max(batches + [args.qhull_grasps]), args.contacts, args.seed)]

    rows = []
    for batch in batches:
        timing = time_jit(batched, *(a[:batch] for a in grasps), repeats=args.repeats)
        rows.append({"method": "epsilon_jax (vmap)", "batch": batch, "compile_s": timing.compile_s,
                     "median_s": timing.median_s, "per_grasp_us": 1e6 * timing.median_s / batch})
        print_row(rows[-1], COLUMNS)

    qhull_inputs = list(zip(*(a[: args.qhull_grasps].astype(np.float64) for a in grasps)))
    qhull_median, reference = time_each(epsilon_qhull, qhull_inputs)
    rows.append({"method": "epsilon_qhull (per grasp)", "batch": args.qhull_grasps, "compile_s": 0.0,
                 "median_s": qhull_median, "per_grasp_us": 1e6 * qhull_median})
    print_row(rows[-1], COLUMNS)

    values = np.asarray(jax.jit(batched)(*(a[: args.qhull_grasps] for a in grasps)), dtype=np.float64)
    agreement = accuracy(values, np.asarray(reference))
    print(f"accuracy vs Qhull on {agreement['grasps']} grasps ({agreement['force_closure_fraction']:.0%} in closure):"
          f" max abs {agreement['max_abs_error']:.2e}, max rel {agreement['max_rel_error']:.2e},"
          f" false closures {agreement['false_closure']}, missed {agreement['missed_closure']}")
    settings = {"contacts": args.contacts, "dtype": args.dtype, "mu": DEFAULT_MU, "num_edges": DEFAULT_NUM_EDGES,
                "num_directions": DEFAULT_NUM_DIRECTIONS, "num_starts": DEFAULT_NUM_STARTS,
                "num_pivots": DEFAULT_NUM_PIVOTS, "repeats": args.repeats, "seed": args.seed}
    write_results(args.out, "epsilon_jax (jit(vmap)) vs epsilon_qhull", settings, rows, accuracy_vs_qhull=agreement)


if __name__ == "__main__":
    main()
