"""Timing of the grasp-quality metric: ``epsilon_jax`` batched with vmap vs ``epsilon_qhull`` per grasp.

Usage::

    python benchmarks/bench_quality.py [--out benchmarks/results/quality_cpu.json] [--contacts 4]
        [--batches 1 400 4000] [--repeats 5] [--qhull-grasps 200] [--dtype float64]

Grasps are random contacts on random spheres/ellipsoids (half of them with force closure, roughly).
``epsilon_jax`` is jitted once per batch size; the compile time is reported separately and the run
time is the median of ``--repeats`` calls (``block_until_ready``). ``epsilon_qhull`` is timed per
grasp over ``--qhull-grasps`` grasps, and the JAX values of the same grasps are compared with it
(max abs / rel error, false closures). Writes a JSON file and prints a table.
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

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


def random_grasps(count, num_contacts, seed):
    """``count`` grasps with contacts on random spheres/ellipsoids: arrays (B, n, 3), (B, n, 3), (B, 3), (B,)."""
    rng = np.random.default_rng(seed)
    points, normals, centres, scales = [], [], [], []
    for index in range(count):
        axes = rng.uniform(0.03, 0.12, 3) if index % 2 == 0 else np.full(3, rng.uniform(0.03, 0.1))
        d = rng.normal(size=(num_contacts, 3))
        if index % 3 == 1:
            d += 1.5 * rng.normal(size=3)  # clustered on one side: often no force closure
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        local = d * axes
        gradient = local / axes**2
        rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        centre = rng.normal(scale=0.2, size=3)
        points.append(local @ rotation.T + centre)
        normals.append(-(gradient / np.linalg.norm(gradient, axis=1, keepdims=True)) @ rotation.T)
        centres.append(centre)
        scales.append(axes.max())
    return np.asarray(points), np.asarray(normals), np.asarray(centres), np.asarray(scales)


def time_call(function, args, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(function(*args))
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/quality_cpu.json")
    parser.add_argument("--contacts", type=int, default=4)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 400, 4000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--qhull-grasps", type=int, default=200)
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    dtype = np.dtype(args.dtype)
    directions = jnp.asarray(make_directions(DEFAULT_NUM_DIRECTIONS, seed=0), dtype)
    batched = jax.vmap(lambda p, n, c, s: epsilon_jax(p, n, c, s, directions=directions))
    grasps = [a.astype(dtype) for a in random_grasps(max(args.batches + [args.qhull_grasps]), args.contacts, args.seed)]

    rows = []
    for batch in args.batches:
        inputs = [a[:batch] for a in grasps]
        function = jax.jit(batched)
        start = time.perf_counter()
        compiled = function.lower(*inputs).compile()
        compile_s = time.perf_counter() - start
        jax.block_until_ready(compiled(*inputs))  # warm-up
        run_s = time_call(compiled, inputs, args.repeats)
        rows.append(
            {
                "method": "epsilon_jax (vmap)",
                "batch": batch,
                "compile_s": compile_s,
                "median_s": run_s,
                "per_grasp_us": 1e6 * run_s / batch,
            }
        )

    qhull_inputs = [a[: args.qhull_grasps].astype(np.float64) for a in grasps]
    reference, qhull_times = [], []
    for p, n, c, s in zip(*qhull_inputs):
        start = time.perf_counter()
        reference.append(epsilon_qhull(p, n, c, s))
        qhull_times.append(time.perf_counter() - start)
    reference = np.asarray(reference)
    qhull_median = statistics.median(qhull_times)
    rows.append(
        {
            "method": "epsilon_qhull (per grasp)",
            "batch": args.qhull_grasps,
            "compile_s": 0.0,
            "median_s": qhull_median,
            "per_grasp_us": 1e6 * qhull_median,
        }
    )
    values = np.asarray(jax.jit(batched)(*[a[: args.qhull_grasps] for a in grasps]), dtype=np.float64)
    closure = reference > 0
    error = values - reference
    accuracy = {
        "grasps": int(args.qhull_grasps),
        "force_closure_fraction": float(closure.mean()),
        "max_abs_error": float(np.max(np.abs(error))),
        "max_rel_error": float(np.max(np.abs(error[closure]) / reference[closure])) if closure.any() else 0.0,
        "min_signed_error": float(np.min(error)),
        "false_closure": int(np.sum(~closure & (values > 0))),
        "missed_closure": int(np.sum(closure & (values == 0))),
    }

    result = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
        },
        "settings": {
            "contacts": args.contacts,
            "dtype": args.dtype,
            "mu": DEFAULT_MU,
            "num_edges": DEFAULT_NUM_EDGES,
            "num_directions": DEFAULT_NUM_DIRECTIONS,
            "num_starts": DEFAULT_NUM_STARTS,
            "num_pivots": DEFAULT_NUM_PIVOTS,
            "repeats": args.repeats,
            "seed": args.seed,
        },
        "timings": rows,
        "accuracy_vs_qhull": accuracy,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")

    print(f"{'method':28s} {'batch':>6s} {'compile s':>10s} {'median s':>10s} {'us/grasp':>10s}")
    for row in rows:
        print(
            f"{row['method']:28s} {row['batch']:6d} {row['compile_s']:10.2f} {row['median_s']:10.5f}"
            f" {row['per_grasp_us']:10.1f}"
        )
    print(
        f"accuracy vs Qhull on {accuracy['grasps']} grasps ({accuracy['force_closure_fraction']:.0%} in closure):"
        f" max abs {accuracy['max_abs_error']:.2e}, max rel {accuracy['max_rel_error']:.2e},"
        f" false closures {accuracy['false_closure']}, missed {accuracy['missed_closure']}"
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
