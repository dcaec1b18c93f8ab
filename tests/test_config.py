"""Configs: the shipped TOML equals the defaults; unknown keys and bad values are errors."""

import tomllib
from pathlib import Path

import pytest

from gpis_jax.errors import ConfigError
from planners.config import Config, config_from_dict, load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_default_toml_equals_builtin_defaults():
    assert load_config(CONFIGS / "default.toml") == Config()
    shipped = tomllib.loads((CONFIGS / "default.toml").read_text())
    assert shipped == Config().to_dict(), "configs/default.toml must list every key of every section"


def test_every_default_key_has_a_comment():
    for line in (CONFIGS / "default.toml").read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            value, _, comment = line.partition("#")
            assert comment.strip(), f"no comment on: {line}"


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_config_loads(path):
    load_config(path)


def test_unknown_key_and_section_are_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown key.*'alpah'.*valid keys"):
        config_from_dict({"planner": {"alpah": 1.0}})
    with pytest.raises(ConfigError, match="unknown section"):
        config_from_dict({"planer": {}})
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner\nalpha = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")


def test_wrong_types_and_ranges_are_errors():
    with pytest.raises(ConfigError, match="expected"):
        config_from_dict({"planner": {"max_steps": "many"}})
    with pytest.raises(ConfigError, match="max_steps"):
        config_from_dict({"planner": {"max_steps": 0}})
    with pytest.raises(ConfigError, match="kernel"):
        config_from_dict({"gpis": {"kernel": "matern"}})
    partial = config_from_dict({"planner": {"alpha": 1}})
    assert partial.planner.alpha == 1.0 and partial.grid == Config().grid
    assert tomllib.loads((CONFIGS / "default.toml").read_text())["planner"]["max_steps"] == Config().planner.max_steps


def test_shipped_configs_are_package_data_and_a_missing_one_is_an_error():
    # configs/ installs as the data package planners.configs (pyproject package-dir), so the tables
    # find their configs in a non-editable install too; a missing one is a named error, never defaults.
    import importlib.resources

    from gpis_jax.errors import ConfigError
    from planners.config import shipped_config

    folder = Path(str(importlib.resources.files("planners.configs")))
    assert sorted(p.name for p in folder.glob("*.toml")) == sorted(p.name for p in CONFIGS.glob("*.toml"))
    for name in ("default", "paper", "table1", "table2", "table3"):
        assert shipped_config(name).read_text() == (CONFIGS / f"{name}.toml").read_text()
    with pytest.raises(ConfigError, match="table9.*shipped: default, fine_surface, paper, table1"):
        shipped_config("table9")


def test_config_option_takes_a_shipped_name(tmp_path, monkeypatch):
    """``--config thin_walls`` (a bare name that is no file) loads the shipped config; a file of that
    name in the working folder wins; an unknown name is the named error listing the shipped ones."""
    from gpis_jax.errors import ConfigError
    from planners.config import load_config

    thin = load_config("thin_walls")
    assert (thin.gpis.num_samples, thin.gpis.sample_normal_weight, thin.gpis.interior) == (150, 0.1, "medial")
    assert load_config("paper") == load_config(CONFIGS / "paper.toml")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").write_text("[gpis]\nnum_samples = 70\n")
    assert load_config("paper").gpis.num_samples == 70
    with pytest.raises(ConfigError, match="'thick_walls' not found.*shipped: default, fine_surface, paper"):
        load_config("thick_walls")
