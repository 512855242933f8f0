"""``servoplan urdf ROBOT``: print the URDF (with its collision primitives) that the checker loads."""

from __future__ import annotations

import argparse
import sys

from servoplan.contract.errors import EXIT_OK, InvalidRobot

NAME = "urdf"
HELP = "print the URDF of a robot (hp20d, ur5, panda) that the collision checker uses"
EPILOG = """examples:
  servoplan urdf hp20d > hp20d.urdf
  servoplan urdf ur5 | head

The HP20D's capsules are written as cylinder + two spheres (URDF has no capsule tag); the checker merges
them into coal capsules after loading (the same solid).
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``ROBOT``."""
    parser.add_argument("robot", metavar="ROBOT", help="hp20d, ur5 or panda")


def robot_file(name: str, kind: str) -> str:
    """The text of a named robot's URDF (``kind="urdf"``) or SRDF (``kind="srdf"``)."""
    from servoplan.robot.model import NAMED_ROBOTS, hp20d_paths, panda_paths, ur5_paths

    if name not in NAMED_ROBOTS:
        hint = " (point2d is planar and has no URDF)" if name == "point2d" else ""
        raise InvalidRobot(f"unknown robot '{name}' (known: {', '.join(NAMED_ROBOTS)}){hint}", field="robot")
    if name == "hp20d":
        urdf, srdf = hp20d_paths()
    elif name == "panda":
        urdf, srdf, _ = panda_paths()
    else:
        urdf, srdf, _ = ur5_paths()
    path = urdf if kind == "urdf" else srdf
    if not path.is_file():
        raise InvalidRobot(f"{kind.upper()} of {name} not found: {path}", field="robot")
    return path.read_text()


def run(args: argparse.Namespace) -> int:
    """Write the URDF to stdout."""
    sys.stdout.write(robot_file(args.robot, "urdf"))
    return EXIT_OK
