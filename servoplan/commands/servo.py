"""``servoplan servo SERVO.json [--plot DIR]``: IBVS in the kinematic simulation (or a free-flying camera)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from servoplan.contract.errors import EXIT_FAILED, EXIT_OK, InvalidRequest

NAME = "servo"
HELP = "run eye-in-hand IBVS on the target box from a servo file; print the result JSON"
EPILOG = """examples:
  servoplan servo examples/servo_hp20d.json                 HP20D, SIFT corners, homography depth
  servoplan servo examples/servo_hp20d_decomposition.json   HP20D, tracked corners, depth from the Malis-Vargas
                                                            decomposition, reference measured in its image
  servoplan servo examples/servo_camera.json --plot out/    free-flying camera, with Figs. 12-15
  servoplan servo servo.json --out result.json

exit code: 0 CONVERGED, 1 any other servo outcome, 2 bad request
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``servoplan servo``."""
    parser.add_argument("file", metavar="SERVO.json", help="the servo file (see the contract)")
    parser.add_argument("--plot", metavar="DIR", help="write the figures (PNG) into DIR")
    parser.add_argument("--out", metavar="RESULT.json", help="also write the result JSON to this file")
    parser.add_argument("--seed", type=int, help="override the file's seed")


def run(args: argparse.Namespace) -> int:
    """Load, run, print; exit 0 only for CONVERGED."""
    from servoplan.cli import emit_json, progress_ticker
    from servoplan.vision.servo import CONVERGED, ServoRequest, run_servo

    path = Path(args.file)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InvalidRequest(f"no such file: {path}", field="file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InvalidRequest(f"not a JSON file: {exc}", field="file") from None
    if args.seed is not None:
        if not isinstance(data, dict):
            raise InvalidRequest("expected a JSON object", field="body")
        data = {**data, "seed": args.seed}
    request = ServoRequest.from_json(data, base_dir=path.parent)
    with progress_ticker("servo (control periods)", total=request.max_iterations + 1) as tick:
        result = run_servo(request, should_stop=tick, keep_frames=64 if args.plot else 0)
    out = result.to_json()
    if args.plot:
        from servoplan.vision.plots import plot_result

        out["plots"] = [str(p) for p in plot_result(result, args.plot, width=request.intrinsics.width,
                                                     height=request.intrinsics.height)]
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    emit_json(out)
    return EXIT_OK if result.status == CONVERGED else EXIT_FAILED
