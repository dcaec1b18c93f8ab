"""The benchmark harness (timing, JSON writer), the shared random-grasp generator, and each bench
script end to end on its smallest settings (so that they keep working when the library changes)."""

import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # benchmarks/ is not an installed package
    sys.path.insert(0, str(ROOT))

from benchmarks import harness  # noqa: E402
from benchmarks.grasps import random_grasps  # noqa: E402
from planners.quality import epsilon_qhull  # noqa: E402


def test_random_grasps_lie_on_their_bodies_with_unit_inward_normals():
    grasps = random_grasps(60, 4, seed=3)
    points, normals, centre, scale = grasps
    assert points.shape == normals.shape == (60, 4, 3) and centre.shape == (60, 3) and scale.shape == (60,)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0, atol=1e-12)
    arm = points - centre[:, None, :]
    assert np.all(np.sum(arm * normals, axis=-1) < 0)  # inward
    assert np.all(np.linalg.norm(arm, axis=-1) <= scale[:, None] + 1e-12)  # the torque scale is the radius
    spheres = arm[1::2]  # odd grasps: spheres, so normal = -radial direction
    np.testing.assert_allclose(normals[1::2], -spheres / np.linalg.norm(spheres, axis=-1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(spheres, axis=-1), np.broadcast_to(scale[1::2, None], (30, 4)), rtol=1e-12)
    for a, b in zip(grasps, random_grasps(60, 4, seed=3)):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(points, random_grasps(60, 4, seed=4).points)
    closure = np.array([epsilon_qhull(*g) > 0 for g in zip(*grasps)])
    assert 0.2 < closure.mean() < 0.8  # a mix, as the quality tests need


def test_time_jit_times_compile_apart_and_returns_the_output():
    timing = harness.time_jit(lambda x, k: x * k, jnp.arange(4.0), 3, static_argnums=(1,), repeats=4)
    np.testing.assert_array_equal(np.asarray(timing.output), [0.0, 3.0, 6.0, 9.0])
    assert timing.compile_s > 0 and timing.median_s > 0 and timing.repeats >= 4
    assert harness.dynamic_args((1, 2, 3), (1,)) == (1, 3)


def test_run_timed_warms_up_and_repeats_until_min_seconds():
    calls = []

    def count(x):
        calls.append(x)
        return x

    median, repeats, output = harness.run_timed(count, 1.0, repeats=2, min_seconds=0.0, warmup=1)
    assert len(calls) == 3 and repeats == 2 and output == 1.0 and median >= 0
    _, repeats, _ = harness.run_timed(lambda: jax.block_until_ready(jnp.ones(3)), repeats=1, min_seconds=0.01)
    assert repeats >= 1
    median, outputs = harness.time_each(lambda a, b: a + b, [(1, 2), (3, 4)])
    assert outputs == [3, 7] and median >= 0


def test_write_results_writes_the_common_schema_atomically(tmp_path):
    path = tmp_path / "sub" / "bench.json"
    harness.write_results(path, "demo", {"n": 1}, [{"batch": 1, "median_s": float("nan")}], extra={"k": 2})
    payload = json.loads(path.read_text())
    assert payload["benchmark"] == "demo" and payload["settings"] == {"n": 1} and payload["extra"] == {"k": 2}
    assert payload["rows"] == [{"batch": 1, "median_s": None}]  # non-finite as null: valid JSON
    environment = payload["environment"]
    assert environment["device"] == harness.device_description() and environment["jax"] == jax.__version__
    assert environment["x64"] is True
    harness.write_results(path, "demo", {"n": 2}, [])  # overwrites (a re-run updates its results)
    assert json.loads(path.read_text())["settings"] == {"n": 2}
    assert sorted(p.name for p in path.parent.iterdir()) == ["bench.json"]  # no temp files left


@pytest.mark.slow
@pytest.mark.parametrize("script, argv", [
    ("bench_gpis", ["--batches", "2", "--repeats", "1", "--min-seconds", "0"]),
    ("bench_hands", ["--hands", "dora", "--methods", "geometric", "--batches", "2", "--repeats", "1", "--min-seconds", "0"]),
    ("bench_planner", ["--batches", "2", "--steps", "2", "--repeats", "1"]),
    ("bench_quality", ["--batches", "2", "--repeats", "1", "--qhull-grasps", "2"]),
])
def test_bench_script_runs_on_its_smallest_settings(tmp_path, capsys, script, argv):
    module = __import__(f"benchmarks.{script}", fromlist=["main"])
    out = tmp_path / f"{script}.json"
    module.main([*argv, "--out", str(out)])
    payload = json.loads(out.read_text())
    assert payload["rows"] and all(row["batch"] >= 1 for row in payload["rows"])
    assert all(row["compile_s"] >= 0 for row in payload["rows"]) and "device" in payload["environment"]
    assert f"wrote {out}" in capsys.readouterr().out
