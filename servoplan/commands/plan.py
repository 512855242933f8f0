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
  servoplan plan examples/hp20d_trajectory_problem.json --trajectory-csv traj.csv
  servoplan plan examples/hp20d_trajectory_problem.json --format joint-trajectory > traj.json

Every segment of the returned path is collision-free at 0.01 rad max-norm resolution (each joint moves at most
0.01 rad between two checked configurations; exact segment tests for point2d); stats.resolution says so.
Exit code: 0 on SUCCESS, 1 on a planning failure (PLANNING_FAILED, TIMED_OUT, ..._IN_COLLISION, NO_IK_SOLUTION),
2 on a bad request (the JSON names the field).

Timed trajectories: "trajectory": {"rate_hz": 100} in the problem adds result.trajectory (t, q, qd, qdd sampled at
the rate, within the robot's velocity and acceleration limits or "limits", through the waypoints without stopping
unless "stop_at_waypoints": true; blends are certified collision-free). --trajectory-csv FILE writes it as CSV
(t, q_<joint>..., qd_<joint>..., qdd_<joint>...); --format joint-trajectory prints it as a ROS
trajectory_msgs/JointTrajectory-shaped JSON instead of the result. Either flag asks for a trajectory at
--rate (default 100 Hz) when the problem does not.
"""

#: the sampling rate (Hz) the export flags ask for when the problem asks for no trajectory
DEFAULT_RATE_HZ = 100.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``PROBLEM``, ``--planner``, ``--time``, ``--seed``, ``--out``, ``--trajectory-csv``, ``--format``, ``--rate``."""
    parser.add_argument("problem", metavar="PROBLEM.json", help="the problem file (see docs / interfaces)")
    parser.add_argument("--planner", help="override the file's planner (lazyprm, rrtconnect, prm, ...)")
    parser.add_argument("--time", type=float, help="override allowed_planning_time (s)")
    parser.add_argument("--seed", type=int, help="override the seed")
    parser.add_argument("--out", metavar="RESULT.json", help="also write the result JSON to this file")
    parser.add_argument("--trajectory-csv", metavar="FILE.csv",
                        help="write the timed trajectory as CSV (t, q_*, qd_*, qdd_*; header names the joints)")
    parser.add_argument("--format", choices=("result", "joint-trajectory"), default="result",
                        help="print the result JSON (default) or the trajectory as a ROS JointTrajectory JSON")
    parser.add_argument("--rate", type=float, metavar="HZ",
                        help=f"override trajectory.rate_hz (default {DEFAULT_RATE_HZ:g} when an export asks for one)")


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


def _one_query_checker(request: Any) -> Any:
    """An arm's checker for this process's one query (``factory.one_query_kind``: no compiled kernel to load);
    imported here, so that a point2d plan loads no arm stack."""
    from servoplan.robot.checking.factory import default_checker, one_query_kind

    return default_checker(request.robot, request.scene, base_dir=request.base_dir, kind=one_query_kind())


def run(args: argparse.Namespace) -> int:
    """Parse, plan, print (and optionally write) the result; exit 0/1 (2 via ``InvalidRequest``)."""
    from ompl import util as ou

    from servoplan.cli import emit_json
    from servoplan.planners.api import RoadmapCache, plan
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
    _ask_for_trajectory(data, args)
    request = PlanRequest.from_json(data, base_dir=Path(args.problem).resolve().parent)
    result = plan(request, cache=RoadmapCache(max_entries=1, checker_factory=_one_query_checker))
    out = result.to_json()
    if args.out:
        _write(args.out, json.dumps(out, indent=2) + "\n", "out")
    if result.trajectory is not None and args.trajectory_csv:
        from servoplan.planners.trajectory import csv_text

        _write(args.trajectory_csv, csv_text(result.trajectory), "trajectory_csv")
    if result.trajectory is not None and args.format == "joint-trajectory":
        from servoplan.planners.trajectory import joint_trajectory

        emit_json(joint_trajectory(result.trajectory))
    else:
        emit_json(out)
    return EXIT_OK if out["status"] == "SUCCESS" else EXIT_FAILED


def _ask_for_trajectory(data: dict[str, Any], args: argparse.Namespace) -> None:
    """``--rate`` sets ``trajectory.rate_hz``; an export flag asks for a trajectory at the default rate."""
    wants = bool(args.trajectory_csv) or args.format == "joint-trajectory"
    if args.rate is not None:
        data["trajectory"] = {"rate_hz": args.rate}
    elif wants and not data.get("trajectory"):
        data["trajectory"] = {"rate_hz": DEFAULT_RATE_HZ}


def _write(path: str, text: str, name: str) -> None:
    try:
        Path(path).write_text(text)
    except OSError as exc:
        raise InvalidRequest(f"cannot write {path}: {exc.strerror or exc}", field=name) from None
