"""``servoplan srdf ROBOT``: print the SRDF (disabled collision pairs) that the checker honours."""

from __future__ import annotations

import argparse
import sys

from servoplan.commands.urdf import robot_file
from servoplan.contract.errors import EXIT_OK

NAME = "srdf"
HELP = "print the SRDF (disabled collision pairs) of a robot (hp20d, ur5, panda)"
EPILOG = """examples:
  servoplan srdf hp20d                      the sampled pairs, with seed and per-pair collision counts
  servoplan srdf hp20d --regenerate         re-derive them now (10 000 seeded samples, ~2 s)
  servoplan srdf ur5                        example-robot-data's ur5.srdf
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``ROBOT``, ``--regenerate``, ``--seed``, ``--samples``."""
    parser.add_argument("robot", metavar="ROBOT", help="hp20d, ur5 or panda")
    parser.add_argument("--regenerate", action="store_true", help="hp20d only: sample the pairs again")
    parser.add_argument("--seed", type=int, default=None, help="with --regenerate: the seed (default: the shipped)")
    parser.add_argument("--samples", type=int, default=None, help="with --regenerate: samples (default 10000)")


def run(args: argparse.Namespace) -> int:
    """Write the SRDF to stdout."""
    if args.regenerate:
        from servoplan.contract.errors import InvalidRequest
        from servoplan.robot.srdf import HP20D_SAMPLES, HP20D_SEED, SrdfOptions, generate_hp20d_srdf

        if args.robot != "hp20d":
            raise InvalidRequest("--regenerate is for hp20d only", field="robot")
        opts = SrdfOptions(
            samples=args.samples if args.samples is not None else HP20D_SAMPLES,
            seed=args.seed if args.seed is not None else HP20D_SEED,
        )
        text, _ = generate_hp20d_srdf(opts)
        sys.stdout.write(text)
        return EXIT_OK
    sys.stdout.write(robot_file(args.robot, "srdf"))
    return EXIT_OK
