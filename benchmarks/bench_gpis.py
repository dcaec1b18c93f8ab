"""Time GPIS mean + Jacobian evaluation (Eq. 5, 24-25) for batches of points, float32 and float64.

For a 60-point fit of a built-in object (75 training samples), one jitted, vmapped call of
``gpis.surface_derivatives`` (value, unit normal, dl/dp, dn/dp by jax.jacfwd) per batch size; the
compile time is measured separately; the time is the median of repeats after compilation with
``block_until_ready``. Writes JSON to ``--out`` and prints a table.

    python benchmarks/bench_gpis.py [--object teacan] [--batches 1,100,1000,10000,100000] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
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

from gpis_jax import gpis as gp  # noqa: E402
from gpis_jax.objects import load_object, sample_surface  # noqa: E402


def time_call(function, args, min_repeats=5, min_seconds=0.5):
    started = time.perf_counter()
    compiled = jax.jit(function).lower(*args).compile()
    compile_s = time.perf_counter() - started
    jax.block_until_ready(compiled(*args))
    times = []
    while len(times) < min_repeats or sum(times) < min_seconds:
        started = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - started)
    return compile_s, statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--object", default="teacan")
    parser.add_argument("--batches", default="1,100,1000,10000,100000")
    parser.add_argument("--out", default="benchmarks/results/gpis_cpu.json")
    args = parser.parse_args(argv)
    samples = sample_surface(load_object(args.object), count=60, seed=0)
    model64, _ = gp.fit(samples.points, samples.normals)
    rng = np.random.default_rng(0)
    rows = []
    for dtype in (jnp.float32, jnp.float64):
        model = model64.astype(dtype)
        for batch in [int(b) for b in args.batches.split(",")]:
            points = jnp.asarray(np.asarray(samples.points)[rng.integers(0, 60, batch)] + rng.normal(size=(batch, 3)) * 0.005, dtype)
            compile_s, seconds = time_call(jax.vmap(lambda p: gp.surface_derivatives(model, p)), (points,))
            rows.append({"dtype": jnp.dtype(dtype).name, "batch": batch, "compile_s": compile_s, "seconds": seconds,
                         "us_per_point": 1e6 * seconds / batch, "points_per_s": batch / seconds})
            print(f"{rows[-1]['dtype']:8s} batch {batch:7d}: {rows[-1]['us_per_point']:9.3f} us/point, "
                  f"{rows[-1]['points_per_s']:12.0f} points/s (compile {compile_s:.2f} s)", flush=True)
    device = jax.devices()[0]
    payload = {"benchmark": "gpis surface_derivatives (mean + jacfwd Jacobian)", "object": args.object,
               "training_samples": int(model64.train_x.shape[0]), "device": f"{device.platform}:{getattr(device, 'device_kind', '')}",
               "machine": platform.processor() or platform.machine(), "jax": jax.__version__, "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(payload, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    with jax.default_matmul_precision("highest"):  # as the planner's entry points do (TF32 off on GPUs)
        main()
