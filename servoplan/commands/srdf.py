"""``servoplan srdf ROBOT|FILE.urdf``: print the SRDF (disabled collision pairs) that the checker honours."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from servoplan.commands.urdf import robot_file
from servoplan.contract.errors import EXIT_OK, InvalidRequest

NAME = "srdf"
HELP = "print the SRDF (disabled collision pairs) of a robot (hp20d, ur5, panda), or generate one for a URDF file"
EPILOG = """examples:
  servoplan srdf hp20d                      the sampled pairs, with seed and per-pair collision counts
  servoplan srdf hp20d --regenerate         re-derive them now (10 000 seeded samples, ~2 s)
  servoplan srdf ur5                        example-robot-data's ur5.srdf
  servoplan srdf my_arm.urdf -o my_arm.srdf  sample a URDF's pairs: adjacent links, pairs never or always in
                                            collision over seeded samples, a local search towards contact for
                                            each "never" pair (the HP20D's method; 4 000 samples by default)

A URDF given to plan/servo/mission without an SRDF gets the same file generated on first use, cached by the
URDF's digest in $SERVOPLAN_CACHE_DIR (default $XDG_CACHE_HOME/servoplan or ~/.cache/servoplan).
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``ROBOT`` or a URDF path, ``--regenerate``, ``--seed``, ``--samples``, ``--out``."""
    parser.add_argument("robot", metavar="ROBOT|FILE.urdf", help="hp20d, ur5, panda, or a URDF file to sample")
    parser.add_argument("--regenerate", action="store_true", help="hp20d: sample the pairs again")
    parser.add_argument("--seed", type=int, default=None,
                        help="with --regenerate or a URDF file: the seed (default: the shipped one, 0 for a file)")
    parser.add_argument("--samples", type=int, default=None,
                        help="with --regenerate or a URDF file: samples (default 10000 for hp20d, 4000 for a file)")
    parser.add_argument("-o", "--out", metavar="FILE.srdf", help="write the SRDF to this file instead of stdout")


def _is_urdf_path(robot: str) -> bool:
    return robot.lower().endswith(".urdf") or "/" in robot or Path(robot).is_file()


def _urdf_srdf(path: Path, seed: int | None, samples: int | None) -> str:
    """Sample the pairs of a URDF file (loaded without any SRDF) and return the SRDF text."""
    import dataclasses

    from servoplan.robot.model import build_robot, urdf_package_dirs
    from servoplan.robot.srdf import AUTO_OPTIONS, generate_disabled_pairs, srdf_xml

    urdf = path.resolve()
    if not urdf.is_file():
        raise InvalidRequest(f"no such file: {path}", field="robot")
    opts = dataclasses.replace(
        AUTO_OPTIONS,
        seed=seed if seed is not None else AUTO_OPTIONS.seed,
        samples=samples if samples is not None else AUTO_OPTIONS.samples,
    )
    robot = build_robot(urdf.stem, urdf, None, urdf_package_dirs(urdf))
    t0 = time.perf_counter()
    report = generate_disabled_pairs(robot, opts)
    reasons = [r for _, _, r in report.disabled]
    sys.stderr.write(
        f"servoplan srdf: {robot.name}: {len(reasons)} of {len(report.pairs)} link pairs disabled "
        f"({reasons.count('Adjacent')} adjacent, {reasons.count('Always')} always, {reasons.count('Never')} never) "
        f"from {opts.samples} samples in {time.perf_counter() - t0:.1f} s\n")
    return srdf_xml(report, robot.name, tip_link=robot.tool_frame, base_link=str(robot.model.frames[1].name),
                    source=str(urdf))


def run(args: argparse.Namespace) -> int:
    """Write the SRDF to stdout (or ``--out``)."""
    if _is_urdf_path(args.robot):
        if args.regenerate:
            raise InvalidRequest("a URDF file is always sampled: drop --regenerate", field="regenerate")
        text = _urdf_srdf(Path(args.robot), args.seed, args.samples)
    elif args.regenerate:
        from servoplan.robot.srdf import HP20D_SAMPLES, HP20D_SEED, SrdfOptions, generate_hp20d_srdf

        if args.robot != "hp20d":
            raise InvalidRequest("--regenerate is for hp20d only (or give a URDF file)", field="robot")
        opts = SrdfOptions(
            samples=args.samples if args.samples is not None else HP20D_SAMPLES,
            seed=args.seed if args.seed is not None else HP20D_SEED,
        )
        text, _ = generate_hp20d_srdf(opts)
    else:
        text = robot_file(args.robot, "srdf")
    if args.out:
        try:
            Path(args.out).write_text(text)
        except OSError as exc:
            raise InvalidRequest(f"cannot write {args.out}: {exc.strerror}", field="out") from None
    else:
        sys.stdout.write(text)
    return EXIT_OK
