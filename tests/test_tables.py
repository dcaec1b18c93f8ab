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
    assert runs == {"dora_sphere_attractor", "allegro_sphere_attractor", "dora_sphere_baseline"}
    payload = json.loads((out / "tables.json").read_text())
    assert set(payload["table1"]) == {"dora", "allegro"} and set(payload["table2"]) == {"baseline", "attractor"}
    assert 0.0 <= payload["table1"]["dora"]["sphere"] <= 1.0
    text = (out / "tables.md").read_text()
    assert "Table I" in text and "Table II" in text and "Table III" in text
    assert main(argv) == 2  # refuses to overwrite
    assert "--force" in capsys.readouterr().err
