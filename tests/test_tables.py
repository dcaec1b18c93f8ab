"""``gpis-grasp tables``: the runs it makes, the tables, figures and per-run files it writes, on hand-made sweeps."""

import json

import pytest

from planners.cli import main


def test_tables_command_writes_tables_and_figures(hand_made_sweeps, tmp_path, capsys):
    """The command's wiring, on hand-made sweeps (``hand_made_sweeps``; the planning of each method is
    tested in tests/test_sweep.py, test_feasibility.py and test_baseline.py): which runs it makes, with
    which configs, what it writes, and that it refuses to overwrite."""
    out = tmp_path / "tables"
    argv = ["tables", "--poses", "4", "--max-steps", "40", "--object", "box", "--quiet", "--out", str(out)]
    assert main(argv) == 0
    assert sorted((hand, method) for hand, _, method, _ in hand_made_sweeps) == [
        ("allegro", "attractor"), ("allegro", "attractor"), ("dora", "attractor"), ("dora", "attractor"), ("dora", "baseline")]
    for _, object_spec, _, config in hand_made_sweeps:  # the command's options reach every run
        assert object_spec == "box" and config.grid.num_azimuth * config.grid.num_polar == 4 and config.planner.max_steps == 40
    names = {p.name for p in out.iterdir()}
    assert {"tables.md", "tables.json", "fig3_box.png", "fig8.png", "fig9.png", "fig10.png", "runs"} <= names
    assert all((out / name).stat().st_size > 1000 for name in names if name.endswith(".png"))
    runs = {p.name for p in (out / "runs").iterdir()}
    assert runs == {"dora_box_attractor_paper", "dora_box_attractor_improved", "allegro_box_attractor_paper",
                    "allegro_box_attractor_improved", "dora_box_baseline"}
    payload = json.loads((out / "tables.json").read_text())
    assert set(payload["table1"]) == {"dora|paper", "dora|improved", "allegro|paper", "allegro|improved"}
    assert set(payload["table2"]) == {"baseline", "dora|paper", "dora|improved"}
    assert set(payload["table1_feasible"]) == set(payload["table1"])
    # the hand-made dora planner runs are all feasible, allegro's and the baseline's none
    assert payload["table1_feasible"]["dora|improved"]["box"] == 1.0 and payload["table1_feasible"]["allegro|paper"]["box"] == 0.0
    assert payload["table2"]["baseline"]["box"] == 0.0
    # the paper's method runs with the improvements off, the improved one with them on
    paper_run = json.loads((out / "runs" / "dora_box_attractor_paper" / "results.json").read_text())
    improved_run = json.loads((out / "runs" / "dora_box_attractor_improved" / "results.json").read_text())
    assert paper_run["config"]["planner"]["collision_gain"] == 0.0 and paper_run["config"]["grid"]["attempts"] == 1
    assert improved_run["config"]["planner"]["collision_gain"] > 0.0 and improved_run["config"]["grid"]["attempts"] > 1
    text = (out / "tables.md").read_text()
    assert "Table I" in text and "Table II" in text and "Table III" in text and "paper's method" in text
    assert main(argv) == 2  # refuses to overwrite
    assert "--force" in capsys.readouterr().err


# ------------------------------------------- "held in physics" (opt-in), on hand-made sweeps of a box

OLD_PAYLOAD_KEYS = {"paper", "table1", "table1_feasible", "table2", "table2_converged", "table3", "runs", "configs"}
OLD_RUN_KEYS = {"hand", "object", "method", "variant", "converged_rate", "feasible_rate", "collision_free_rate",
                "force_closure_rate", "quality_mean_feasible", "median_steps_converged", "us_per_pose_step",
                "wall_s_plan", "compile_s", "poses", "device"}
OLD_PER_RUN_HEADER = ("| hand | object | method | converged | feasible | mean quality (feasible) | median steps (converged) "
                      "| us/pose-step | planning s | compile s |")


@pytest.fixture()
def hand_made_sweeps(monkeypatch):
    """``run_sweep`` replaced by hand-made two-pose sweeps on the built-in box, with a real GPIS of it
    (planning is not under test here, the tables and physics are): dora's planner runs pinch the box at pose 0 (the grasp of
    tests/test_validate.py) and stand 20 cm away at pose 1, both marked feasible; allegro's runs and
    the baseline have no feasible grasp."""
    import numpy as np

    from gpis_jax import gpis as gp
    from gpis_jax.objects import load_object, sample_surface
    from hands.kinematics import load_hand
    from planners import tables
    from planners.grid import PalmGrid
    from planners.result import GraspResult, result_rates
    from planners.sweep import Sweep

    source = load_object("box")
    samples = sample_surface(source, count=60, seed=0)
    surface = np.asarray(samples.points)
    model, _ = gp.fit(samples.points, samples.normals)  # Figs. 8-10 trace a plan on it
    centre = np.asarray(source.mesh.bounds.mean(0))
    calls = []

    def run_sweep(hand_spec, object_spec, config, *, method="attractor", progress=True):
        calls.append((hand_spec, object_spec, method, config))
        hand = load_hand(hand_spec)
        count, n, dof = 2, hand.n_fingers, hand.dof
        shapes = {"palm_pos": (count, 3), "palm_rot": (count, 3, 3), "q": (count, dof), "position_error": (count, n),
                  "normal_error_deg": (count, n), "contact_points": (count, n, 3), "contact_normals": (count, n, 3),
                  "contact_distance": (count, n),
                  "attractors": (count, n, 3), "contact_variance": (count, n), "variance_negative": (count, n),
                  "attempt_feasible": (count, 1), "attempt_planned": (count, 1)}
        fields = {name: np.zeros(shapes.get(name, (count,))) for name in GraspResult._fields}
        works = hand_spec == "dora" and method == "attractor"
        for name in ("converged", "on_surface", "collision_free", "self_collision_free", "force_closure", "feasible",
                     "within_limits", "variance_negative", "attempt_feasible"):
            fields[name] = np.full(fields[name].shape, works)
        fields["attempt_planned"] = np.ones((count, 1), bool)
        fields.update(palm_pos=np.array([centre - [0.215, 0, 0], centre - [0.415, 0, 0]]),
                      palm_rot=np.tile(np.eye(3), (count, 1, 1)), reason=np.zeros(count, int), steps=np.full(count, 30),
                      attempt=np.zeros(count, int),
                      quality=np.full(count, 0.1 if works else 0.0))
        if hand_spec == "dora":
            fields["q"] = np.tile([0.0, 0.1, 0.0, 0.0, 0.1, 0.0, 0.1, 0.0], (count, 1))
        result = GraspResult(**fields)
        summary = {"hand": {"name": hand.name, "dof": dof, "fingers": list(hand.finger_names)},
                   "object": {"name": "box", "source": "builtin", "spec": "box", "scale": None}, "method": method,
                   **result_rates(result),
                   "timing": {"us_per_pose_step_amortised": 1.0, "wall_s_plan_without_compile": 0.5, "compile_s": 2.0},
                   "device": "cpu:hand-made", "config": config.to_dict()}
        grid = PalmGrid(result.palm_pos, result.palm_rot, np.array([0.0, np.pi]), np.zeros(count), np.full(count, 0.2))
        return Sweep(summary=summary, result=result, grid=grid, gpis=model, hand=hand, surface_points=surface)

    monkeypatch.setattr(tables, "run_sweep", run_sweep)
    return calls


def test_tables_gain_held_in_physics_only_when_asked(hand_made_sweeps, tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from planners import figures
    from planners.config import Config, ValidationConfig
    from planners.tables import TABLE_NAMES, compute_tables, write_tables

    configs = {name: Config() for name in TABLE_NAMES}
    plain = compute_tables(("box",), configs, progress=False)
    assert len(hand_made_sweeps) == 5  # dora x 2 variants, allegro x 2, the baseline
    # without the option: exactly the tables as they were (no new key, column or table)
    assert set(plain.payload) == OLD_PAYLOAD_KEYS
    assert all(set(run) == OLD_RUN_KEYS for run in plain.payload["runs"])
    assert OLD_PER_RUN_HEADER in plain.markdown.splitlines()
    assert "physics" not in plain.markdown and not plain.validations

    held = compute_tables(("box",), configs, progress=False, validate=ValidationConfig(tests="lift"), validate_limit=1)
    # with it: the same tables, plus a physics table and a per-run column
    lines = held.markdown.splitlines()
    for line in plain.markdown.splitlines():
        assert line in lines or (line.startswith("|") and any(other.startswith(line) for other in lines))
    assert "### Table I (ours, physics): held in physics (test A / test B), share of feasible" in lines
    assert "held in physics A / B (share of feasible)" in held.markdown
    assert set(held.payload) == OLD_PAYLOAD_KEYS | {"table1_held", "validation"}
    assert held.payload["validation"]["tests"] == ["lift"] and held.payload["validation"]["config"]["grasps"] == "feasible"
    table = held.payload["table1_held"]
    assert set(table) == {"dora|paper", "dora|improved", "allegro|paper", "allegro|improved"}
    for row, cells in table.items():
        cell = cells["box"]
        if row.startswith("dora"):
            assert cell["validated"] == 1 and cell["feasible"] == 2  # --limit 1 of 2 feasible
            assert 0.0 <= cell["lift"] <= 1.0 and cell["push"] is None  # test B not run
        else:
            assert cell["validated"] == 0 and cell["lift"] is None and cell["push"] is None
    physics = lines[lines.index("### Table I (ours, physics): held in physics (test A / test B), share of feasible"):]
    assert any(line.startswith("| Allegro (16 DoF), improved | - |") for line in physics)
    dora_row = next(line for line in physics if line.startswith("| Dora-like (3 fingers, 8 DoF), improved |"))
    assert dora_row.endswith(" / - (n=1) |") and "%" in dora_row
    for run in held.payload["runs"]:
        assert set(run) == OLD_RUN_KEYS | {"held_in_physics"}
        share = run["held_in_physics"]["lift"]
        assert share is None or 0.0 <= share <= 1.0

    # the validation files are written beside each run's sweep files
    monkeypatch.setattr(figures, "trace_figures", lambda sweep, config: [plt.figure() for _ in range(3)])
    write_tables(held, tmp_path / "tables")
    run = tmp_path / "tables" / "runs" / "dora_box_attractor_improved"
    assert {"results.json", "grasps.npz", "validation.json", "validation.npz"} <= {p.name for p in run.iterdir()}
    assert json.loads((run / "validation.json").read_text())["validated"] == 1
    assert json.loads((tmp_path / "tables" / "tables.json").read_text())["table1_held"] == json.loads(
        json.dumps(table))
