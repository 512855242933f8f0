"""``servoplan demo``: the paper's scenario (plan -> execute -> servo) running live in the 3-D viewer, on the
HP20D (default), the UR5 or the Panda."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

NAME = "demo"
HELP = "open the default mission (Lazy PRM plan, execution, IBVS) running in the 3-D viewer"
EPILOG = """examples:
  servoplan demo                          viewer on http://127.0.0.1:8080; the mission starts when a browser connects
  servoplan demo --port 8090 --features track --hold 0
  servoplan demo --no-wait --hold 60      start at once, keep serving 60 s after the mission, then exit
  servoplan demo --pause-at 12            hold the mission 60 s at servo iteration 12 (docs/viewer.png)
  servoplan demo --robot ur5              the UR5 (camera on tool0) in a table cell sized for it
  servoplan demo --robot panda            the Panda (camera on the hand, beside the fingers)

stdout: {"url": ...} at start, then {"url": ..., "mission": <mission result>} when it ends.
Exit code: 0 when the mission converged, 1 otherwise.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``servoplan demo``."""
    parser.add_argument("--host", default="127.0.0.1", help="viewer bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8080, help="viewer port (default 8080; 0 = any free one)")
    parser.add_argument("--robot", choices=("hp20d", "ur5", "panda"), default="hp20d",
                        help="the arm (default hp20d); the UR5 and the Panda run in a table cell of their size")
    parser.add_argument("--planner", default="lazyprm", help="planner name (default lazyprm)")
    parser.add_argument("--features", choices=("sift", "track", "truth"), default=None,
                        help="servo features (default: the mission's, sift)")
    parser.add_argument("--wait-client", type=float, default=120.0, metavar="S",
                        help="wait up to S seconds for a browser before starting (default 120)")
    parser.add_argument("--no-wait", action="store_true", help="start the mission at once")
    parser.add_argument("--hold", type=float, default=None, metavar="S",
                        help="keep serving S seconds after the mission (default: until Ctrl-C)")
    parser.add_argument("--no-env-map", action="store_true", help="plain lights (faster first frame in software WebGL)")
    parser.add_argument("--pause-at", type=int, default=None, metavar="N",
                        help="hold the mission at servo iteration N (for a mid-mission screenshot)")
    parser.add_argument("--pause-s", type=float, default=60.0, metavar="S", help="how long to hold (default 60 s)")


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    """Start the viewer, print its URL, run the default mission in it, keep serving."""
    from servoplan.cli import emit_json
    from servoplan.contract.errors import InvalidRequest
    from servoplan.web.viewer import start_viewer

    if args.hold is not None and args.hold < 0:
        raise InvalidRequest("must be >= 0 seconds", field="hold")
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)  # a container's stop ends the demo like Ctrl-C
    viewer = start_viewer(args.host, args.port, robot=args.robot, environment_map=not args.no_env_map,
                          collapse_planner=True)
    try:
        emit_json({"url": viewer.url})
        controls = viewer.controls
        assert controls is not None
        controls.planner.value = args.planner
        data = controls.mission_request()
        if args.features:
            data["features"] = args.features
        if not args.no_wait:
            sys.stderr.write(f"servoplan demo: open {viewer.url} (the mission starts when a browser connects)\n")
            deadline = time.monotonic() + max(args.wait_client, 0.0)
            while not viewer.server.get_clients() and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(1.5)  # let the page draw the cell first
        sys.stderr.write("servoplan demo: running the mission\n")
        job = controls.submit("mission", lambda: controls.run_mission(data, args.pause_at, args.pause_s))
        try:
            if job is not None:
                job.result()
        except KeyboardInterrupt:
            controls.request_stop()
            job.result(timeout=30)
        result = controls.last_result or {"status": "FAILED", "message": str(controls.status.content)}
        sys.stderr.write(f"servoplan demo: mission {result.get('status')}; still serving {viewer.url}"
                         f"{'' if args.hold is not None else ' (Ctrl-C to quit)'}\n")
        try:
            if args.hold is None:
                while True:
                    time.sleep(3600)
            else:
                time.sleep(args.hold)
        except KeyboardInterrupt:
            pass
        emit_json({"url": viewer.url, "mission": result})
        return 0 if result.get("status") == "CONVERGED" else 1
    finally:
        viewer.stop()
