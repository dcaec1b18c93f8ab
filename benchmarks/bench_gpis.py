"""Time GPIS mean + Jacobian evaluation (Eq. 5, 24-25) for batches of points, float32 and float64.

For a fit of a built-in object (``[gpis]`` defaults: 60 surface samples, 75 training samples), one
jitted, vmapped call of ``gpis.surface_derivatives`` (value, unit normal, dl/dp, dn/dp by
jax.jacfwd) per batch size, at full matmul precision (as the planner's entry points run). Compile
time apart, run time = median of repeats after a warm-up (``benchmarks/harness.py``). Points are
training samples jittered by 5 mm. Writes JSON to ``--out`` and prints one line per row.

    python benchmarks/bench_gpis.py [--object teacan] [--batches 1,100,1000,10000,100000] [--repeats 5]
        [--min-seconds 0.5] [--out FILE]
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
from gpis_jax import gpis as gp  # noqa: E402
from gpis_jax.pipeline import fit_object  # noqa: E402
from gpis_jax.precision import full_precision  # noqa: E402

COLUMNS = (("dtype", "8s"), ("batch", "7d"), ("us_per_point", "9.3f"), ("points_per_s", "12.0f"), ("compile_s", "6.2f"))


@full_precision
def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--object", default="teacan")
    parser.add_argument("--batches", default="1,100,1000,10000,100000", help="comma-separated batch sizes")
    parser.add_argument("--repeats", type=int, default=5, help="at least this many timed calls")
    parser.add_argument("--min-seconds", type=float, default=0.5, help="and at least this long in total")
    parser.add_argument("--out", default="benchmarks/results/gpis_cpu.json")
    args = parser.parse_args(argv)
    fitted = fit_object(args.object, gp.GPISConfig())
    samples = np.asarray(fitted.samples.points)
    rng = np.random.default_rng(0)
    rows = []
    for dtype in (jnp.float32, jnp.float64):
        model = fitted.model.astype(dtype)
        for batch in parse_list(args.batches, int):
            points = jnp.asarray(samples[rng.integers(0, len(samples), batch)] + rng.normal(size=(batch, 3)) * 0.005, dtype)
            timing = time_jit(jax.vmap(lambda p: gp.surface_derivatives(model, p)), points,
                              repeats=args.repeats, min_seconds=args.min_seconds)
            rows.append({"dtype": jnp.dtype(dtype).name, "batch": batch, "compile_s": timing.compile_s,
                         "seconds": timing.median_s, "repeats": timing.repeats,
                         "us_per_point": 1e6 * timing.median_s / batch, "points_per_s": batch / timing.median_s})
            print_row(rows[-1], COLUMNS)
    settings = {"object": args.object, "surface_samples": len(samples),
                "training_samples": int(fitted.model.train_x.shape[0]), "matmul_precision": "highest"}
    write_results(args.out, "gpis surface_derivatives (mean + jacfwd Jacobian)", settings, rows)


if __name__ == "__main__":
    main()
