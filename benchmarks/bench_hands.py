"""Time ``fingertip_frames`` + ``hand_jacobian`` (one jitted, vmapped call) per hand, dtype and batch.

For each built-in hand, Jacobian method ("autodiff": jax.jacfwd through MJX, the default;
"geometric": from MJX joint axes/anchors), float32 and float64, and each batch of random
configurations (random palm poses, joint angles uniform inside the limits): the compile time
(lower + compile) and the median wall time of repeated calls after a warm-up
(``benchmarks/harness.py``), also per configuration. Writes JSON to ``--out``, prints one line per row.

    python benchmarks/bench_hands.py [--out benchmarks/results/hands_cpu.json] [--hands dora,leap]
        [--methods autodiff,geometric] [--batches 1,400,4000] [--repeats 5] [--min-seconds 1.0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # from a checkout: benchmarks.* importable

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)  # the float64 rows; float32 rows cast explicitly

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.harness import parse_list, print_row, time_jit, write_results  # noqa: E402
from hands.kinematics import JACOBIAN_METHODS, builtin_hands, fingertip_frames, hand_jacobian, load_hand  # noqa: E402
from hands.se3 import so3_exp  # noqa: E402

COLUMNS = (("hand", "8s"), ("method", "10s"), ("dtype", "8s"), ("batch", "6d"), ("compile_s", "7.2f"),
           ("median_s", "9.5f"), ("per_config_us", "9.2f"))


def random_inputs(hand, batch, dtype, seed=0):
    """``batch`` random (palm_pos (B, 3) m, palm_rot (B, 3, 3), q (B, dof) inside the limits) in ``dtype``."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(np.asarray(hand.q_lower), np.asarray(hand.q_upper), size=(batch, hand.dof))
    palm_pos = rng.uniform(-0.3, 0.3, size=(batch, 3))
    palm_rot = np.asarray(jax.vmap(so3_exp)(jnp.asarray(rng.normal(size=(batch, 3)))))
    return tuple(jnp.asarray(a, dtype) for a in (palm_pos, palm_rot, q))


def frames_and_jacobian(hand, method):
    """The batched function timed: frames and Jacobian of every configuration."""
    def one(palm_pos, palm_rot, q):
        return (fingertip_frames(hand, palm_pos, palm_rot, q),
                hand_jacobian(hand, palm_pos, palm_rot, q, method=method))

    return jax.vmap(one)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/hands_cpu.json", help="JSON output path")
    parser.add_argument("--hands", default=",".join(builtin_hands()), help="comma-separated hand names")
    parser.add_argument("--batches", default="1,400,4000", help="comma-separated batch sizes")
    parser.add_argument("--methods", default=",".join(JACOBIAN_METHODS), help="comma-separated Jacobian methods")
    parser.add_argument("--repeats", type=int, default=5, help="at least this many timed calls")
    parser.add_argument("--min-seconds", type=float, default=1.0, help="and at least this long in total")
    args = parser.parse_args(argv)
    rows = []
    for name in parse_list(args.hands):
        hand = load_hand(name)
        for method in parse_list(args.methods):
            for dtype in ("float32", "float64"):
                for batch in parse_list(args.batches, int):
                    timing = time_jit(frames_and_jacobian(hand, method), *random_inputs(hand, batch, jnp.dtype(dtype)),
                                      repeats=args.repeats, min_seconds=args.min_seconds)
                    rows.append({"hand": name, "dof": hand.dof, "method": method, "dtype": dtype, "batch": batch,
                                 "compile_s": timing.compile_s, "median_s": timing.median_s,
                                 "per_config_us": 1e6 * timing.median_s / batch, "repeats": timing.repeats})
                    print_row(rows[-1], COLUMNS)
    write_results(args.out, "fingertip_frames + hand_jacobian, jit(vmap)", {"hands": args.hands, "methods": args.methods},
                  rows)


if __name__ == "__main__":
    main()
