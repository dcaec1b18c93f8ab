"""The default float32 path, run as users run it (the rest of the suite forces float64 in conftest).

A fresh interpreter (no conftest, so JAX's default 32-bit mode) plans a small improved-method sweep
of the 4-finger hand, with every clearance task active, and judges it at every level: every array is
finite and float32, rotations stay orthonormal, joints stay within their limits, and the levels
are consistent. This is the planner + sweep + quality chain in the precision the CLI uses.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r'''
import json
import jax
import numpy as np
from planners.config import Config, apply_overrides
from planners.sweep import run_sweep

assert not jax.config.jax_enable_x64
config = apply_overrides(Config(), poses=9, max_steps=120)
sweep = run_sweep("allegro", "teacan", config, progress=False)
r, hand = sweep.result, sweep.hand
arrays = {name: getattr(r, name) for name in ("palm_pos", "palm_rot", "q", "quality", "penetration", "self_penetration",
                                              "contact_points", "contact_normals", "attractors", "position_error")}
gram = np.einsum("bij,bkj->bik", r.palm_rot, r.palm_rot)
print(json.dumps({
    "x64": bool(jax.config.jax_enable_x64),
    "dtype": sweep.summary["dtype"],
    "array_dtypes": sorted({str(a.dtype) for name, a in arrays.items() if name in ("palm_pos", "q", "attractors")}),
    "non_finite": [name for name, a in arrays.items() if not np.all(np.isfinite(a))],
    "orthonormal_error": float(np.max(np.abs(gram - np.eye(3)))),
    "within_limits": bool(np.all((r.q >= np.asarray(hand.q_lower)) & (r.q <= np.asarray(hand.q_upper)))),
    "levels_consistent": bool(np.array_equal(r.feasible, r.on_surface & r.collision_free & r.self_collision_free
                                             & r.force_closure)),
    "quality_nonnegative": bool(np.all(r.quality >= 0)),
    "on_surface_rate": float(r.on_surface.mean()),
}))
'''


def test_improved_sweep_in_float32_is_finite_and_consistent():
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    env.update(JAX_PLATFORMS="cpu", MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", SCRIPT], env=env, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["x64"] is False and report["dtype"] == "float32"
    assert report["array_dtypes"] == ["float32"]
    assert report["non_finite"] == []
    assert report["orthonormal_error"] < 1e-4
    assert report["within_limits"] and report["levels_consistent"] and report["quality_nonnegative"]
    assert report["on_surface_rate"] > 0  # 120 steps bring some fingertips onto the surface
