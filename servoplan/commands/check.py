"""``servoplan check PROBLEM.json``: the collision verdict of every configuration listed under ``"configs"``."""

from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path
from typing import Any

from servoplan.contract.errors import EXIT_OK, InvalidRequest, InvalidRobot

NAME = "check"
HELP = 'print whether each configuration of the problem file\'s "configs" is in collision ([true, false, ...])'
EPILOG = """examples:
  servoplan check problem.json          {"robot": "hp20d", "scene": {...}, "configs": [[0, 0, 0, 0, 0, 0], ...]}
  servoplan check problem.json --valid  print validity instead (true = within limits and collision-free)

true = in collision. Without "configs", the problem's start (and joint goal) are checked. Configurations
outside the joint limits are rejected with an error naming them (exit code 2). The file may carry the other
keys of a planning problem (start, goal, planner, ...); they are ignored here.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``PROBLEM`` and ``--valid``."""
    parser.add_argument("problem", metavar="PROBLEM.json", help="problem file with robot, scene and configs")
    parser.add_argument("--valid", action="store_true", help="print validity (true = free) instead of collision")


def read_json_file(path: str, field: str = "problem") -> Any:
    """A JSON document from a file, or ``InvalidRequest`` naming the problem."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InvalidRequest(f"cannot read {path}: {exc.strerror or exc}", field=field) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidRequest(f"{path} is not valid JSON: {exc}", field=field) from None


def _configs(data: dict[str, Any]) -> tuple[list[Any], str]:
    if "configs" in data:
        configs = data["configs"]
        if not isinstance(configs, list):
            raise InvalidRequest("expected a list of joint vectors", field="configs")
        return configs, "configs"
    out = [data[k] for k in ("start", "goal") if k in data]
    if not out:
        raise InvalidRequest('needs "configs" (a list of joint vectors)', field="configs")
    return out, "start/goal"


def check_problem(data: Any, base_dir: Path | None = None) -> list[bool]:
    """Collision flags of the problem's configurations (true = in collision).

    Parameters
    ----------
    data : dict
        ``{"robot", "scene", "configs": [[...], ...]}`` (other problem keys ignored).
    base_dir : Path, optional
        Folder that relative robot file paths resolve against.
    """
    from servoplan.robot.scene import Scene

    if not isinstance(data, dict):
        raise InvalidRequest("expected a JSON object", field="body")
    if "robot" not in data:
        raise InvalidRequest("required (hp20d, ur5, panda, point2d or {urdf, srdf})", field="robot")
    robot_spec = data["robot"]
    scene = Scene.from_json(data.get("scene", {}), prefix="scene")
    configs, field = _configs(data)
    if robot_spec == "point2d":
        return _check_planar(data, scene, configs, field)
    from servoplan.robot.checking.factory import default_checker, one_query_kind
    from servoplan.robot.model import load_robot

    robot = load_robot(robot_spec, base_dir=base_dir)
    checker = default_checker(robot, scene, base_dir=base_dir, kind=one_query_kind())
    out = []
    for i, q in enumerate(configs):
        name = f"{field}[{i}]" if field == "configs" else ("start", "goal")[i]
        qv = robot.validate_q(q, name)
        out.append(bool(checker.in_collision(qv)))
    return out


def _check_planar(data: dict[str, Any], scene: Any, configs: list[Any], field: str) -> list[bool]:
    try:
        planar = importlib.import_module("servoplan.robot.checking.planar")
    except ModuleNotFoundError:
        raise InvalidRobot("the point2d robot is not available in this build", field="robot") from None
    from servoplan.robot.validation import as_vector

    bounds = data.get("bounds")
    checker = planar.PlanarChecker(bounds, scene.polygons)
    out = []
    for i, q in enumerate(configs):
        name = f"{field}[{i}]" if field == "configs" else ("start", "goal")[i]
        qv = as_vector(q, 2, name)
        lo, hi = checker.bounds[:, 0], checker.bounds[:, 1]
        bad = [k for k in range(2) if not lo[k] <= qv[k] <= hi[k]]
        if bad:  # like an arm's joint limits: outside the bounds is a bad request, not a collision verdict
            k = bad[0]
            raise InvalidRequest(f"{qv[k]:.6g} is outside the bounds [{lo[k]:.6g}, {hi[k]:.6g}]", field=f"{name}[{k}]")
        out.append(not bool(checker.is_valid(qv)))
    return out


def run(args: argparse.Namespace) -> int:
    """Print the verdicts as a JSON list."""
    from servoplan.cli import emit_json

    data = read_json_file(args.problem)
    flags = check_problem(data, base_dir=Path(args.problem).resolve().parent)
    emit_json([not f for f in flags] if args.valid else flags)
    return EXIT_OK
