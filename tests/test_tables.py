"""``gpis-grasp tables`` end to end on a tiny grid: every table, figure and per-run file is written."""

import json

import pytest

from planners.cli import main


@pytest.mark.slow
def test_tables_command_writes_tables_and_figures(tmp_path, capsys):
    out = tmp_path / "tables"
    argv = ["tables", "--poses", "4", "--max-steps", "40", "--object", "sphere", "--quiet", "--out", str(out)]
    assert main(argv) == 0
    names = {p.name for p in out.iterdir()}
    assert {"tables.md", "tables.json", "fig3_sphere.png", "fig8.png", "fig9.png", "fig10.png", "runs"} <= names
    runs = {p.name for p in (out / "runs").iterdir()}
    assert runs == {"dora_sphere_attractor_paper", "dora_sphere_attractor_improved", "allegro_sphere_attractor_paper",
                    "allegro_sphere_attractor_improved", "dora_sphere_baseline"}
    payload = json.loads((out / "tables.json").read_text())
    assert set(payload["table1"]) == {"dora|paper", "dora|improved", "allegro|paper", "allegro|improved"}
    assert set(payload["table2"]) == {"baseline", "dora|paper", "dora|improved"}
    assert set(payload["table1_feasible"]) == set(payload["table1"])
    for row in payload["table1"].values():
        assert 0.0 <= row["sphere"] <= 1.0
    # the paper's method really ran with the improvements off, the improved one with them on
    paper_run = json.loads((out / "runs" / "dora_sphere_attractor_paper" / "results.json").read_text())
    improved_run = json.loads((out / "runs" / "dora_sphere_attractor_improved" / "results.json").read_text())
    assert paper_run["config"]["planner"]["collision_gain"] == 0.0
    assert improved_run["config"]["planner"]["collision_gain"] > 0.0
    text = (out / "tables.md").read_text()
    assert "Table I" in text and "Table II" in text and "Table III" in text and "paper's method" in text
    assert main(argv) == 2  # refuses to overwrite
    assert "--force" in capsys.readouterr().err
