"""The CLI imports per command: ``--version`` and ``--help`` import no planner, robot, vision or service stack, and
a point2d plan imports neither Pinocchio/coal nor OpenCV nor the HTTP service (``sys.modules`` of a fresh
interpreter; how long it takes is measured by ``servoplan bench cli``, not here)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("numpy", "scipy", "ompl", "pinocchio", "coal", "cv2", "fastapi", "uvicorn", "httpx", "pydantic", "viser",
         "matplotlib", "servoplan.planners", "servoplan.robot", "servoplan.vision", "servoplan.service",
         "servoplan.bench")
#: what a point2d plan has no use for
NOT_FOR_POINT2D = ("pinocchio", "coal", "cv2", "fastapi", "uvicorn", "httpx", "viser", "matplotlib",
                   "servoplan.service", "servoplan.vision", "servoplan.bench", "servoplan.robot.checking.exact")

PROBE = """
import json, sys
from servoplan.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
roots = sorted({m for m in sys.modules})
sys.stderr.write("\\nMODULES " + json.dumps(roots) + "\\n")
sys.exit(code or 0)
"""


def imported(*argv: str) -> tuple[int, set[str], str]:
    """Run ``servoplan ARGV`` in a fresh interpreter; its exit code, ``sys.modules`` at the end, stdout."""
    r = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=300,
                       cwd=ROOT, stdin=subprocess.DEVNULL)
    line = next(x for x in r.stderr.splitlines() if x.startswith("MODULES "))
    return r.returncode, set(json.loads(line[len("MODULES "):])), r.stdout


def loaded(modules: set[str], name: str) -> bool:
    return name in modules or any(m.startswith(name + ".") for m in modules)


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["plan", "--help"], ["servo", "--help"]])
def test_version_and_help_import_no_heavy_stack(argv: list[str]) -> None:
    code, modules, out = imported(*argv)
    assert code == 0
    assert "servoplan" in out
    heavy = [name for name in HEAVY if loaded(modules, name)]
    assert heavy == [], f"servoplan {' '.join(argv)} imported {heavy}"


def test_bench_help_lists_every_bench_without_running_one() -> None:
    code, modules, out = imported("bench", "--help")
    assert code == 0
    for name in ("checker", "2d", "6d", "compare", "mbm", "ibvs", "queue", "grid", "cli"):
        assert name in out
    assert not loaded(modules, "servoplan.service.app")


def test_a_point2d_plan_imports_no_arm_vision_or_service_stack() -> None:
    code, modules, out = imported("plan", "examples/point2d_problem.json")
    assert code == 0, out
    assert json.loads(out)["status"] == "SUCCESS"
    assert loaded(modules, "ompl") and loaded(modules, "servoplan.planners")
    extra = [name for name in NOT_FOR_POINT2D if loaded(modules, name)]
    assert extra == [], f"a point2d plan imported {extra}"


def test_an_unknown_command_still_fails_with_usage() -> None:
    r = subprocess.run([sys.executable, "-m", "servoplan.cli", "no-such-command"], capture_output=True, text=True,
                       timeout=120, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and "invalid choice" in r.stderr
