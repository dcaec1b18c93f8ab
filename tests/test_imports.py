"""The package layering of gpis_jax/__init__.py and hands/__init__.py, checked on the source."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_BASE = {"errors", "safe_math", "config", "files", "precision"}
PRODUCT = ("gpis_jax", "hands", "planners")


def _imports(path: Path) -> set[str]:
    """Absolute module names imported by a file (relative imports resolved against its package)."""
    package = path.parent.relative_to(ROOT).as_posix().replace("/", ".")
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package if node.level else ""
            for _ in range(max(node.level - 1, 0)):
                base = base.rpartition(".")[0]
            module = ".".join(part for part in (base, node.module or "") if part)
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)
    return names


def _files(package: str):
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("path", _files("hands"), ids=lambda p: p.name)
def test_hands_imports_only_the_shared_base_of_gpis_jax(path):
    used = {name.split(".")[1] for name in _imports(path) if name.startswith("gpis_jax.")}
    assert used <= SHARED_BASE, f"{path.name} imports gpis_jax.{sorted(used - SHARED_BASE)}"
    assert not any(name.split(".")[0] == "planners" for name in _imports(path))


@pytest.mark.parametrize("path", _files("gpis_jax"), ids=lambda p: p.name)
def test_gpis_jax_never_imports_hands_or_planners(path):
    assert not any(name.split(".")[0] in ("hands", "planners") for name in _imports(path))
    if path.stem in SHARED_BASE:
        used = {name.split(".")[1] for name in _imports(path) if name.startswith("gpis_jax.")}
        assert used <= SHARED_BASE, f"shared-base module {path.name} imports gpis_jax.{sorted(used - SHARED_BASE)}"


@pytest.mark.parametrize("path", [p for package in PRODUCT for p in _files(package)], ids=lambda p: p.name)
def test_product_code_never_imports_benchmarks(path):
    assert not any(name.split(".")[0] == "benchmarks" for name in _imports(path))


def test_the_check_sees_imports():
    # The parser must find the imports it polices, or every test above would pass vacuously.
    assert "gpis_jax.safe_math" in _imports(ROOT / "hands" / "kinematics.py")
    assert "planners.config" in _imports(ROOT / "planners" / "sweep.py")
