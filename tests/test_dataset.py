"""Scale-out (planners/batching.py, planners/dataset.py): several objects in one sharded run.

The sharding tests run in a fresh interpreter with 4 forced CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4``, which must be set before JAX starts) and
float64; the objects are spheres, whose plans do not amplify float rounding (planners/batching.py
docstring), so a pose planned in another batch or on another device must end the same way.
"""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh

from gpis_jax.errors import OptionError
from planners.dataset import dataset_objects, grasps_csv, summary_markdown

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import dataclasses, json, sys
    from pathlib import Path
    import jax, jax.numpy as jnp
    from planners import dataset
    from planners.config import apply_overrides, load_config

    out = Path(sys.argv[1])
    assert jax.local_device_count() == 4, jax.devices()
    config = apply_overrides(load_config(None), poses=16, max_steps=60)
    # every attempt in one batch: 4 attempts x 16 poses x 2 objects (32 rows per device) is what hung on
    # 4 forced devices of a 2-core host while the IK factorised with batched LAPACK (planners/ik.py)
    config = config.replace(grid=dataclasses.replace(config.grid, retry="all", attempts=4))
    objects = dataset.dataset_objects(["sphere", str(out / "ball.obj")])
    quiet = dict(progress=False, log=lambda *a: None, dtype=jnp.float64)
    for devices in (4, 1):
        dataset.run_dataset(["dora"], objects, config, out / f"d{devices}", devices=devices, **quiet)

    # an interrupted run: the job dies while writing its second object
    write_sweep, calls = dataset.write_sweep, []
    def dies_on_second(*args, **kwargs):
        calls.append(args[1])
        if len(calls) == 2:
            raise KeyboardInterrupt("preempted")
        return write_sweep(*args, **kwargs)
    dataset.write_sweep = dies_on_second
    try:
        dataset.run_dataset(["dora"], objects, config, out / "r", devices=4, **quiet)
    except KeyboardInterrupt:
        pass
    dataset.write_sweep = write_sweep
    first = out / "r" / "dora" / "sphere" / "results.json"
    stamp = first.stat().st_mtime_ns
    summary = dataset.run_dataset(["dora"], objects, config, out / "r", devices=4, resume=True, **quiet)
    record = json.loads((out / "r" / "runs" / "process-0.json").read_text())["runs"][-1]
    json.dump({"interrupted_writes": [str(c) for c in calls], "first_untouched": first.stat().st_mtime_ns == stamp,
               "resumed": record["planned"], "skipped": record["resumed_skipped"],
               "pairs": [p["object"] for p in summary["pairs"]]}, open(out / "resume.json", "w"))
""")


OUTCOMES = ("reason", "steps", "feasible", "converged", "attempt")
NUMBERS = ("q", "palm_pos", "palm_rot", "attractors", "quality")


def _ball(path: Path) -> None:
    trimesh.creation.icosphere(subdivisions=3, radius=0.045).export(path)


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharded")
    _ball(out / "ball.obj")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_ENABLE_X64="1",
               JAX_PLATFORMS="cpu", GPIS_GRASP_NO_CACHE="1", PYTHONPATH=str(ROOT))
    run = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    return out


def _arrays(directory: Path) -> dict:
    with np.load(directory / "grasps.npz") as arrays:
        return {name: arrays[name] for name in OUTCOMES + NUMBERS}


def _assert_same_plans(one: dict, other: dict, where: str, max_flips: int = 1) -> None:
    """The same outcome pose for pose, but for at most ``max_flips`` poses; the numbers of the others
    equal up to rounding that 60 planning steps amplify (measured ~1e-3 rad on these spheres, 0.035 rad
    on a pose next to a flipped one: batch sizes vectorise differently, see planners/batching.py); a pose
    mixed up with another differs by a palm position of centimetres and angles of tenths of a radian. The flips: a pose that ends right at a stopping threshold can end converged in one
    run and stalled in the other from the same rounding (measured: 1 of these 32 poses with the
    default 0.5 mm fingertip clearance, none with 1.5 mm), and a pose whose attempts (palm rolls) found
    symmetric grasps of nearly equal epsilon on the sphere can keep another attempt (``attempt`` is an
    outcome: measured 2026-12-25, 1 of these 32 poses, palm 4 cm elsewhere, every other outcome equal),
    so the runs are identical up to float rounding, not bit for bit (README, "Many objects")."""
    same = np.ones(np.shape(one["reason"]), bool)
    for field in OUTCOMES:
        same &= np.asarray(one[field] == other[field])
    assert (~same).sum() <= max_flips, f"{where}: poses {np.flatnonzero(~same)} ended differently"
    for field in NUMBERS:  # joint angles, rotations: 0.035 rad measured next to a flipped pose; metres: 1e-2
        atol = 5e-2 if field in ("q", "palm_rot") else 1e-2
        np.testing.assert_allclose(one[field][same], other[field][same], rtol=0, atol=atol, err_msg=f"{where} {field}")


@pytest.mark.slow
def test_sharded_sweep_equals_the_single_device_sweep_pose_for_pose(sharded):
    for name in ("sphere", "ball"):
        _assert_same_plans(_arrays(sharded / "d1" / "dora" / name), _arrays(sharded / "d4" / "dora" / name), name)
    document = json.loads((sharded / "d4" / "runs" / "process-0.json").read_text())["runs"][-1]
    assert document["devices"] == 4 and document["hands"]["dora"]["devices"] == 4
    assert document["hands"]["dora"]["poses_per_s_per_device"] > 0
    assert json.loads((sharded / "d1" / "runs" / "process-0.json").read_text())["runs"][-1]["devices"] == 1


def test_each_object_planned_on_its_own_model(sharded):
    """Stacking must not mix the objects up: the ball (r = 4.5 cm) and the built-in sphere (4 cm) differ,
    and each feasible grasp's fingertips lie on its own object."""
    radii = {}
    for name in ("sphere", "ball"):
        arrays = np.load(sharded / "d4" / "dora" / name / "grasps.npz")
        centre = arrays["surface_points"].mean(axis=0)
        radii[name] = np.linalg.norm(arrays["surface_points"] - centre, axis=1).mean()
        feasible = arrays["feasible"]
        assert feasible.sum() >= 8
        tips = np.linalg.norm(arrays["contact_points"][feasible] - centre, axis=-1)
        np.testing.assert_allclose(tips, radii[name], atol=0.0035)  # fingertips on this object's surface
    assert radii["ball"] - radii["sphere"] > 0.004


def test_summary_pools_the_pairs_and_lists_every_grasp(sharded):
    summary = json.loads((sharded / "d4" / "summary.json").read_text())
    assert [p["object"] for p in summary["pairs"]] == ["sphere", "ball"] and summary["hands"] == ["dora"]
    feasible = sum(p["counts"]["feasible"] for p in summary["pairs"])
    assert summary["overall"]["poses"] == 32 and summary["overall"]["feasible"] == feasible
    assert summary["by_hand"]["dora"]["feasible_rate"] == pytest.approx(feasible / 32)
    rows = (sharded / "d4" / "grasps.csv").read_text().splitlines()
    assert len(rows) == 1 + 32 and rows[0].startswith("hand,object,pose,converged")
    header = rows[0].split(",")
    first = dict(zip(header, rows[1].split(",")))
    quat = np.array([float(first[k]) for k in ("palm_qw", "palm_qx", "palm_qy", "palm_qz")])
    assert abs(np.linalg.norm(quat) - 1) < 1e-5 and len(first["q"].split()) == 8  # dora: 8 joints
    assert sum(int(dict(zip(header, r.split(",")))["feasible"]) for r in rows[1:]) == feasible
    assert "| sphere |" in (sharded / "d4" / "summary.md").read_text()
    assert grasps_csv(sharded / "d4", summary).decode().splitlines() == rows  # rebuilt from the files alone
    assert summary_markdown(summary) == (sharded / "d4" / "summary.md").read_text()


def test_resume_replans_only_the_unfinished_object(sharded):
    state = json.loads((sharded / "resume.json").read_text())
    assert len(state["interrupted_writes"]) == 2  # the first object was written, the job died on the second
    assert state["first_untouched"] and state["skipped"] == 1
    assert [p["object"] for p in state["resumed"]] == ["ball"] and state["pairs"] == ["sphere", "ball"]
    runs = json.loads((sharded / "r" / "runs" / "process-0.json").read_text())["runs"]
    assert len(runs) == 1  # the resumed run's record (the killed one left none)
    for name in ("sphere", "ball"):  # the interrupted run's object, and the one resumed alone: the same plans
        _assert_same_plans(_arrays(sharded / "d1" / "dora" / name), _arrays(sharded / "r" / "dora" / name), name)


@pytest.mark.slow
def test_two_processes_with_jax_distributed_plan_and_merge(tmp_path):
    _ball(tmp_path / "ball.obj")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = dict(os.environ, JAX_PLATFORMS="cpu", GPIS_GRASP_NO_CACHE="1", PYTHONPATH=str(ROOT),
               XLA_FLAGS="--xla_force_host_platform_device_count=2")  # each process shards over its own 2
    command = [sys.executable, "-m", "planners.cli", "sweep", "--hand", "dora", "--object", "sphere",
               "--object", str(tmp_path / "ball.obj"), "--poses", "4", "--max-steps", "30", "--quiet", "--devices", "2",
               "--out", str(tmp_path / "out"), "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    workers = [subprocess.Popen(command + ["--process-id", str(i)], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True) for i in range(2)]
    outputs = [worker.communicate(timeout=600) for worker in workers]
    for worker, (stdout, stderr) in zip(workers, outputs):
        assert worker.returncode == 0, stderr[-3000:]
    assert "process 1: planned 1 pairs" in outputs[1][0] and "2 (hand, object) pairs" in outputs[0][0]
    records = [json.loads((tmp_path / "out" / "runs" / f"process-{i}.json").read_text())["runs"][-1] for i in range(2)]
    assert [[p["object"] for p in r["planned"]] for r in records] == [["sphere"], ["ball"]]
    assert all(r["processes"] == 2 and r["devices"] == 2 for r in records)  # --devices 2
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [p["object"] for p in summary["pairs"]] == ["sphere", "ball"] and summary["processes"] == 2


def test_dataset_objects_from_a_folder_names_and_duplicates(tmp_path):
    for folder in ("025_mug/google_16k", "025_mug/tsdf", "003_box/google_16k"):
        (tmp_path / folder).mkdir(parents=True)
        _ball(tmp_path / folder / "textured.obj")
    (tmp_path / "notes.txt").write_text("not a mesh")
    objects = dataset_objects(["sphere"], str(tmp_path))
    assert [o.name for o in objects] == ["sphere", "003_box", "025_mug"]
    assert objects[2].spec.endswith("025_mug/google_16k/textured.obj")  # the first of the mug's files
    for folder in ("a", "b", "empty"):
        (tmp_path / "x" / folder).mkdir(parents=True)
    _ball(tmp_path / "x" / "a" / "ball.obj")
    _ball(tmp_path / "x" / "b" / "ball.obj")
    with pytest.raises(OptionError, match="both named 'ball'"):
        dataset_objects([str(tmp_path / "x" / "a" / "ball.obj"), str(tmp_path / "x" / "b" / "ball.obj")])
    with pytest.raises(OptionError, match="no mesh or point-cloud file"):
        dataset_objects([], str(tmp_path / "x" / "empty"))
    with pytest.raises(OptionError, match="not a directory"):
        dataset_objects([], str(tmp_path / "missing"))


def test_dataset_refuses_existing_results_before_planning(tmp_path, capsys):
    from planners.cli import main

    (tmp_path / "out" / "dora" / "sphere").mkdir(parents=True)
    (tmp_path / "out" / "dora" / "sphere" / "results.json").write_text("{}")
    code = main(["sweep", "--hand", "dora", "--object", "sphere", "--object", "box", "--poses", "4", "--quiet",
                 "--out", str(tmp_path / "out")])
    assert code == 2 and "already holds results.json" in capsys.readouterr().err
    assert not (tmp_path / "out" / "dora" / "box").exists()
    code = main(["sweep", "--hand", "dora", "--hand", "dora", "--object", "sphere", "--out", str(tmp_path / "o2")])
    assert code == 2 and "given twice" in capsys.readouterr().err
    code = main(["sweep", "--hand", "dora", "--object", "sphere", "--object", "box", "--devices", "3",
                 "--out", str(tmp_path / "o3")])
    assert code == 2 and "local device" in capsys.readouterr().err
