"""Time ``fingertip_frames`` + ``hand_jacobian`` (one jitted, vmapped call) per hand, dtype and batch.

For each built-in hand, Jacobian method ("autodiff": jax.jacfwd through MJX, the default;
"geometric": from MJX joint axes/anchors), float32 and float64, and batches of 1, 400 and 4000
random configurations (random palm poses, joint angles uniform inside the limits) it reports the
compile time (lower + compile) and the median wall time of repeated calls after compilation
(``block_until_ready``), also per configuration. Writes JSON to ``--out`` and prints a table.

    python benchmarks/bench_hands.py [--out benchmarks/results/hands_cpu.json] [--hands dora,leap]
        [--methods autodiff,geometric] [--batches 1,400,4000]
"""

from __future__ import annotations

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

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from hands.kinematics import JACOBIAN_METHODS, builtin_hands, fingertip_frames, hand_jacobian, load_hand  # noqa: E402
from hands.se3 import so3_exp  # noqa: E402


def _inputs(hand, batch, dtype, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(np.asarray(hand.q_lower), np.asarray(hand.q_upper), size=(batch, hand.dof))
    palm_pos = rng.uniform(-0.3, 0.3, size=(batch, 3))
    palm_rot = np.asarray(jax.vmap(so3_exp)(jnp.asarray(rng.normal(size=(batch, 3)))))
    return tuple(jnp.asarray(a, dtype) for a in (palm_pos, palm_rot, q))


def time_hand(hand, batch, dtype, method="autodiff", min_repeats=5, min_seconds=1.0):
    """Compile time and median call time (s) of the batched frames + Jacobian for one setting."""
    def one(palm_pos, palm_rot, q):
        return (fingertip_frames(hand, palm_pos, palm_rot, q),
                hand_jacobian(hand, palm_pos, palm_rot, q, method=method))

    args = _inputs(hand, batch, dtype)
    started = time.perf_counter()
    compiled = jax.jit(jax.vmap(one)).lower(*args).compile()
    compile_s = time.perf_counter() - started
    jax.block_until_ready(compiled(*args))  # warm-up
    times = []
    while len(times) < min_repeats or sum(times) < min_seconds:
        started = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - started)
    median = statistics.median(times)
    return {"compile_s": compile_s, "median_s": median, "per_config_us": 1e6 * median / batch,
            "repeats": len(times)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/hands_cpu.json", help="JSON output path")
    parser.add_argument("--hands", default=",".join(builtin_hands()), help="comma-separated hand names")
    parser.add_argument("--batches", default="1,400,4000", help="comma-separated batch sizes")
    parser.add_argument("--methods", default=",".join(JACOBIAN_METHODS), help="comma-separated Jacobian methods")
    args = parser.parse_args(argv)
    rows = []
    load_average = os.getloadavg() if hasattr(os, "getloadavg") else None
    print(f"{'hand':8s} {'method':10s} {'dtype':8s} {'batch':>6s} {'compile s':>10s} {'median ms':>10s} "
          f"{'us/config':>10s}")
    for name in args.hands.split(","):
        hand = load_hand(name)
        for method in args.methods.split(","):
            for dtype in ("float32", "float64"):
                for batch in (int(b) for b in args.batches.split(",")):
                    result = {"hand": name, "dof": hand.dof, "method": method, "dtype": dtype, "batch": batch,
                              **time_hand(hand, batch, jnp.dtype(dtype), method)}
                    rows.append(result)
                    print(f"{name:8s} {method:10s} {dtype:8s} {batch:6d} {result['compile_s']:10.2f} "
                          f"{1e3 * result['median_s']:10.3f} {result['per_config_us']:10.2f}", flush=True)
    report = {
        "what": "fingertip_frames + hand_jacobian, jit(vmap), after compile, median wall time",
        "load_average_at_start": load_average,
        "jax": jax.__version__, "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()], "cpu_count": os.cpu_count(),
        "platform": platform.platform(), "results": rows,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
