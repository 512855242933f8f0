"""The import contracts of ``pyproject.toml`` hold (import-linter, run for real through ``tools/lint_imports.py``),
and the check fails on a copy of the sources with one upward import or a forbidden native import added."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "lint_imports.py"


def lint(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), "--root", str(root)], capture_output=True, text=True,
                          timeout=300, stdin=subprocess.DEVNULL)


@pytest.fixture
def copy(tmp_path: Path) -> Path:
    """The repository's Python sources and pyproject.toml (no data, no .git) in a temporary folder."""
    dest = tmp_path / "src"
    shutil.copytree(ROOT, dest, ignore=shutil.ignore_patterns(".git", ".venv", "data", "docs", "examples", "tests",
                                                              "__pycache__", "*.png", "*.stl", "*.STL", "*.obj"))
    return dest


def test_the_import_contracts_hold() -> None:
    r = lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Contracts: 2 kept, 0 broken." in r.stdout


def test_an_upward_import_breaks_the_layers_contract(copy: Path) -> None:
    model = copy / "robot" / "model.py"
    model.write_text(model.read_text() + "\n\ndef _upward():\n    from servoplan.service import app  # noqa\n")
    r = lint(copy)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "servoplan.robot is not allowed to import servoplan.service" in r.stdout
    assert "servoplan.robot.model -> servoplan.service.app" in r.stdout


def test_a_runtime_module_importing_the_benchmarks_breaks_the_layers_contract(copy: Path) -> None:
    jobs = copy / "service" / "jobs.py"
    jobs.write_text(jobs.read_text() + "\n\nfrom servoplan.bench import common  # noqa\n")
    r = lint(copy)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "servoplan.service is not allowed to import servoplan.bench" in r.stdout


def test_pinocchio_outside_the_robot_package_breaks_the_native_contract(copy: Path) -> None:
    problem = copy / "planners" / "problem.py"
    problem.write_text(problem.read_text() + "\n\nimport pinocchio  # noqa\n")
    r = lint(copy)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "only servoplan.robot imports pinocchio and coal BROKEN" in r.stdout
    assert "servoplan.planners.problem -> pinocchio" in r.stdout
