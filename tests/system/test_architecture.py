"""The layers of docs/architecture.md hold: import-linter's contracts (pyproject.toml) pass on
this tree and fail on a copy of it with one import against them."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("elsd", "plant_emulator")


def lint_imports(tree: Path) -> subprocess.CompletedProcess:
    """`lint-imports` on the packages in `tree` with the contracts of its pyproject.toml."""
    script = Path(sys.executable).with_name("lint-imports")
    command = str(script) if script.exists() else shutil.which("lint-imports")
    assert command, "lint-imports not installed: pip install -e '.[test]'"
    env = {**os.environ, "PYTHONPATH": str(tree), "COLUMNS": "200", "NO_COLOR": "1"}
    return subprocess.run([command, "--no-cache"], cwd=tree, env=env, capture_output=True,
                          text=True, timeout=120)


def test_the_import_contracts_hold():
    result = lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Contracts: 2 kept, 0 broken." in result.stdout


@pytest.mark.parametrize("module, back_edge, broken", [
    # the foundation importing a process
    ("elsd/schema.py", "import elsd.daemon", "elsd.schema is not allowed to import elsd.daemon"),
    # the physics importing a control law
    ("plant_emulator/model.py", "import elsd.control", "plant_emulator.model is not allowed to import elsd.control"),
    # the daemon importing the offline simulation: allowed by the layers, refused by its own contract
    ("elsd/daemon/loop.py", "import elsd.sim.engine", "elsd.daemon is not allowed to import elsd.sim"),
])
def test_the_contracts_fail_on_a_back_edge(tmp_path, module, back_edge, broken):
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__", "data"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    with open(tmp_path / module, "a") as source:
        source.write(f"\n{back_edge}  # a deliberate back-edge\n")
    result = lint_imports(tmp_path)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "Contracts: 1 kept, 1 broken." in result.stdout
    assert broken in result.stdout, result.stdout


def test_docs_architecture_names_every_module_of_the_enforced_layers():
    import tomllib
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    (layers,) = [c["layers"] for c in contracts if c["type"] == "layers"]
    picture = (ROOT / "docs" / "architecture.md").read_text()
    modules = [m.strip() for layer in layers for m in layer.replace("|", ":").split(":")]
    assert [m for m in modules if m not in picture] == []
