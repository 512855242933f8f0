"""``servoplan plan PROBLEM.json``: plan one problem and print the contract's result JSON."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from servoplan.contract.errors import EXIT_FAILED, EXIT_OK, InvalidRequest

NAME = "plan"
HELP = "plan a path for the problem file (Lazy PRM or any OMPL planner) and print the result JSON"
EPILOG = """examples:
  servoplan plan examples/hp20d_problem.json
  servoplan plan examples/point2d_problem.json --planner rrtconnect --time 2 --seed 3
  servoplan plan problem.json --out result.json

Every segment of the returned path is collision-free at 0.01 rad max-norm resolution (each joint moves at most
0.01 rad between two checked configurations; exact segment tests for point2d); stats.resolution says so.
Exit code: 0 on SUCCESS, 1 on a planning failure (PLANNING_FAILED, TIMED_OUT, ..._IN_COLLISION, NO_IK_SOLUTION),
2 on a bad request (the JSON names the field).
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``PROBLEM``, ``--planner``, ``--time``, ``--seed``, ``--out``."""
    parser.add_argument("problem", metavar="PROBLEM.json", help="the problem file (see docs / interfaces)")
    parser.add_argument("--planner", help="override the file's planner (lazyprm, rrtconnect, prm, ...)")
    parser.add_argument("--time", type=float, help="override allowed_planning_time (s)")
    parser.add_argument("--seed", type=int, help="override the seed")
    parser.add_argument("--out", metavar="RESULT.json", help="also write the result JSON to this file")


def _read(path: str) -> Any:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InvalidRequest(f"cannot read {path}: {exc.strerror or exc}", field="problem") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidRequest(f"{path} is not valid JSON: {exc}", field="problem") from None


def run(args: argparse.Namespace) -> int:
    """Parse, plan, print (and optionally write) the result; exit 0/1 (2 via ``InvalidRequest``)."""
    from ompl import util as ou

    from servoplan.cli import emit_json
    from servoplan.planners.api import plan
    from servoplan.planners.problem import PlanRequest

    ou.setLogLevel(ou.LOG_WARN)  # OMPL's info lines go to stdout, which carries the JSON
    data = _read(args.problem)
    if not isinstance(data, dict):
        raise InvalidRequest("expected a JSON object", field="problem")
    if args.planner is not None:
        data["planner"] = args.planner
    if args.time is not None:
        data["allowed_planning_time"] = args.time
    if args.seed is not None:
        data["seed"] = args.seed
    request = PlanRequest.from_json(data, base_dir=Path(args.problem).resolve().parent)
    out = plan(request).to_json()
    if args.out:
        try:
            Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
        except OSError as exc:
            raise InvalidRequest(f"cannot write {args.out}: {exc.strerror or exc}", field="out") from None
    emit_json(out)
    return EXIT_OK if out["status"] == "SUCCESS" else EXIT_FAILED
