"""``servoplan ik``: inverse kinematics for a pose, printed as JSON."""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path
from typing import Any

from servoplan.contract.errors import EXIT_FAILED, EXIT_OK, InvalidRequest

NAME = "ik"
HELP = "solve inverse kinematics for a link pose (DLS with random restarts, colliding solutions rejected)"
EPILOG = """examples:
  servoplan ik hp20d --xyz 1.2 0.1 0.9 --rpy 0 1.5708 0      tool0 pose, seed 0
  servoplan ik ur5 --xyz 0.4 0.2 0.3 --rpy 3.1416 0 0 --seed 3
  servoplan ik hp20d --link camera_optical --xyz 1.3 0 1.2 --rpy 3.1416 0 -1.5708
  servoplan ik request.json                                  {"robot", "xyz", "rpy", "link", "seed", "q0", "scene"}

The result has "status" SUCCESS or NO_IK_SOLUTION, "q" (rad), "residual" (SE(3) log-error norm) and the pose
error; exit code 0 on success, 1 when no solution was found, 2 on a bad request. Without a scene, solutions
are only checked for self-collision (--no-collision turns the check off).
"""

@functools.cache
def request_model() -> type:
    """``IKRequest``, the JSON body of ``servoplan ik FILE`` (and of HTTP ``POST /ik``); made on first use, so
    that importing this module (``servoplan --help``) does not import pydantic."""
    from typing import Annotated

    from pydantic import BaseModel, ConfigDict, Field

    Finite = Annotated[float, Field(allow_inf_nan=False)]
    Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]

    class IKRequest(BaseModel):
        """The JSON body of ``servoplan ik FILE`` (and of HTTP ``POST /ik``)."""

        model_config = ConfigDict(extra="forbid")

        robot: str | dict[str, Any]
        xyz: Vec3
        rpy: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
        link: str | None = None
        q0: list[Finite] | None = None
        seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
        scene: dict[str, Any] | None = None
        collision: bool = True
        restarts: Annotated[int, Field(ge=0, le=10_000)] | None = None

    return IKRequest


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``servoplan ik``."""
    parser.add_argument("robot", metavar="ROBOT|FILE", help="robot name (hp20d, ur5) or a JSON request file")
    parser.add_argument("--xyz", nargs=3, type=float, metavar=("X", "Y", "Z"), help="target position (m)")
    parser.add_argument("--rpy", nargs=3, type=float, metavar=("R", "P", "Y"), help="target roll-pitch-yaw (rad)")
    parser.add_argument("--link", default=None, help="frame to place (default: the tool frame, tool0)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the random restarts (default 0)")
    parser.add_argument("--scene", default=None, help="scene JSON file (or 'paper'): reject colliding solutions")
    parser.add_argument("--no-collision", action="store_true", help="do not reject colliding solutions")


def _request_from_args(args: argparse.Namespace) -> tuple[Any, Path | None]:
    from servoplan.robot.validation import parse

    spec = args.robot
    path = Path(spec)
    base_dir: Path | None = None
    if spec.endswith(".json") or path.is_file():
        try:
            data = json.loads(path.read_text())
        except OSError as exc:
            raise InvalidRequest(f"cannot read {spec}: {exc.strerror or exc}", field="file") from None
        except json.JSONDecodeError as exc:
            raise InvalidRequest(f"not valid JSON: {exc}", field="file") from None
        if not isinstance(data, dict):
            raise InvalidRequest("expected a JSON object", field="body")
        base_dir = path.resolve().parent
    else:
        if args.xyz is None:
            raise InvalidRequest("--xyz X Y Z is required with a robot name", field="xyz")
        data = {"robot": spec, "xyz": list(args.xyz)}
        if args.rpy is not None:
            data["rpy"] = list(args.rpy)
    for key in ("xyz", "rpy", "link", "seed"):
        val = getattr(args, key)
        if val is not None:
            data[key] = list(val) if isinstance(val, list) else val
    if args.no_collision:
        data["collision"] = False
    if args.scene is not None:
        if args.scene == "paper":
            from servoplan.robot.scene import paper_workspace

            data["scene"] = paper_workspace().to_json()
        else:
            try:
                data["scene"] = json.loads(Path(args.scene).read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise InvalidRequest(f"cannot read scene {args.scene}: {exc}", field="scene") from None
    return parse(request_model(), data), base_dir


def solve_request(req: Any, base_dir: Path | None = None) -> dict[str, Any]:
    """Solve an ``IKRequest`` (``request_model()``); the JSON result (``status`` SUCCESS or NO_IK_SOLUTION)."""
    import numpy as np

    from servoplan.robot.kinematics import IKOptions, fk, ik, pose_error
    from servoplan.robot.model import load_robot
    from servoplan.robot.scene import Scene, matrix_from_xyz_rpy

    t0 = time.perf_counter()
    robot = load_robot(req.robot, base_dir=base_dir)
    link = req.link if req.link is not None else robot.tool_frame
    robot.frame_id(link)
    target = matrix_from_xyz_rpy(req.xyz, req.rpy)
    q0 = robot.validate_q(req.q0, "q0") if req.q0 is not None else None
    is_valid = None
    if req.collision:
        from servoplan.robot.checking.factory import default_checker, one_query_kind

        scene = Scene.from_json(req.scene) if req.scene is not None else Scene()
        is_valid = default_checker(robot, scene, kind=one_query_kind()).is_valid
    elif req.scene is not None:
        Scene.from_json(req.scene)  # still validate it
    options = IKOptions() if req.restarts is None else IKOptions(restarts=req.restarts)
    res = ik(robot, target, frame=link, q0=q0, rng=np.random.default_rng(req.seed), is_valid=is_valid,
             options=options)
    trans, rot = pose_error(target, fk(robot, res.q, link))
    return {
        "status": "SUCCESS" if res.success else "NO_IK_SOLUTION",
        "robot": robot.name,
        "link": link,
        "q": [float(v) for v in res.q],
        "residual": float(res.residual),
        "pose_error": {"translation_m": trans, "rotation_deg": rot},
        "iterations": res.iterations,
        "restarts": res.restarts,
        "rejected": res.rejected,
        "collision_checked": is_valid is not None,
        "time_s": time.perf_counter() - t0,
    }


def run(args: argparse.Namespace) -> int:
    """Entry point of ``servoplan ik``."""
    from servoplan.cli import emit_json

    req, base_dir = _request_from_args(args)
    out = solve_request(req, base_dir)
    emit_json(out)
    return EXIT_OK if out["status"] == "SUCCESS" else EXIT_FAILED
