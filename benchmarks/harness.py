"""What every benchmark shares: timing, the machine it ran on, one JSON writer, one row printer.

Timing rule (as MJX's benchmarks do): the compile time (``lower`` + ``compile``) is measured apart
from the run time; the run time is the MEDIAN wall time of repeated calls after one warm-up call,
each ended with ``jax.block_until_ready``. Results are written by :func:`write_results` only, as

    {"benchmark": ..., "environment": environment(), "settings": {...}, "rows": [...], ...extra}

atomically (``gpis_jax.files``: temp file + rename), so an interrupted run never leaves half a file.

The scripts run from a checkout (``python benchmarks/bench_X.py``) and put the repository root on
``sys.path`` themselves, so that ``benchmarks.*`` resolves. Product code never imports ``benchmarks``.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import jax

from gpis_jax import files
from planners.sweep import device_description  # the one home of the device string (results.json has it too)

_LOAD_AT_START = list(os.getloadavg()) if hasattr(os, "getloadavg") else None  # at import: before the bench runs


class Timing(NamedTuple):
    """compile_s: lower + compile (s, 0 for host code); median_s: median run time (s) after the
    warm-up; repeats: how many runs the median is over; output: the last run's output."""

    compile_s: float
    median_s: float
    repeats: int
    output: Any


def compile_timed(function: Callable, *args, static_argnums: Sequence[int] = ()):
    """``(compiled, compile_s)``: ``jax.jit(function, static_argnums).lower(*args).compile()``, timed.

    The compiled function takes only the non-static arguments (see :func:`dynamic_args`).
    """
    started = time.perf_counter()
    compiled = jax.jit(function, static_argnums=tuple(static_argnums)).lower(*args).compile()
    return compiled, time.perf_counter() - started


def dynamic_args(args: Sequence, static_argnums: Sequence[int] = ()) -> tuple:
    """``args`` without the static ones: what a compiled function is called with."""
    return tuple(a for i, a in enumerate(args) if i not in set(static_argnums))


def run_timed(function: Callable, *args, repeats: int = 5, min_seconds: float = 0.0, warmup: int = 1):
    """``(median_s, repeats, output)`` of ``function(*args)``: ``warmup`` untimed calls, then at least
    ``repeats`` timed calls and at least ``min_seconds`` of them in total; every call is blocked on."""
    output = None
    for _ in range(warmup):
        output = jax.block_until_ready(function(*args))
    times: list[float] = []
    while len(times) < max(repeats, 1) or sum(times) < min_seconds:
        started = time.perf_counter()
        output = jax.block_until_ready(function(*args))
        times.append(time.perf_counter() - started)
    return statistics.median(times), len(times), output


def time_jit(function: Callable, *args, static_argnums: Sequence[int] = (), repeats: int = 5,
             min_seconds: float = 0.0) -> Timing:
    """Compile ``function`` for ``args`` (timed), warm up, then the median of repeated calls."""
    compiled, compile_s = compile_timed(function, *args, static_argnums=static_argnums)
    median_s, count, output = run_timed(compiled, *dynamic_args(args, static_argnums), repeats=repeats,
                                        min_seconds=min_seconds)
    return Timing(compile_s, median_s, count, output)


def time_each(function: Callable, inputs: Sequence[tuple]):
    """Host code called once per input tuple: ``(median_s per call, outputs)`` (no compile, no warm-up)."""
    times, outputs = [], []
    for args in inputs:
        started = time.perf_counter()
        outputs.append(function(*args))
        times.append(time.perf_counter() - started)
    return statistics.median(times), outputs


def environment() -> dict:
    """Where a benchmark ran: device, backend, JAX version, float64 on or off, host and load."""
    return {
        "device": device_description(),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "jax": jax.__version__,
        "x64": bool(jax.config.jax_enable_x64),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_at_start": _LOAD_AT_START,  # other work on the machine disturbs the timings
    }


def write_results(path, benchmark: str, settings: dict, rows: list[dict], **extra) -> Path:
    """Write the benchmark's JSON (schema in the module docstring) atomically to ``path``; returns it."""
    path = Path(path)
    payload = {"benchmark": benchmark, "environment": environment(), "settings": settings, "rows": rows, **extra}
    files.write_all(path.parent, {path.name: files.json_bytes(payload)})
    print(f"wrote {path}")
    return path


def print_row(row: dict, columns: Sequence[tuple[str, str]]) -> None:
    """Print one result row as ``key value`` pairs, ``columns``: ``(key, format spec)``, e.g. ``("batch", "6d")``."""
    print("  ".join(f"{key} {format(row[key], spec)}" for key, spec in columns), flush=True)


def parse_list(text: str, kind=str) -> list:
    """A comma-separated command-line list, e.g. ``"1,400,4000"`` -> ``[1, 400, 4000]`` with ``kind=int``."""
    return [kind(item) for item in text.split(",") if item.strip()]
