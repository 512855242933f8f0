"""Viewer demo: the HP20D cell in the browser, a Lazy PRM roadmap streaming in, the path played back.

Starts ``servoplan.web.viewer.start_viewer`` on loopback, plans from the joint start to a joint goal on
``paper_workspace()`` with ``servoplan.planners.api.plan`` (the viewer's ``planning`` view is the planner's
``events``: the roadmap, candidate paths and enhancement seeds appear as they happen), loads the path into
the Playback folder and plays it. The control panel's buttons (Plan, Execute, Servo, Mission) do the same
interactively; ``servoplan demo`` runs the whole mission.

Run: ``python examples/viewer_demo.py --port 8080`` and open the printed address.
See also: ``web/viewer.py`` (node tree), ``web/planning_view.py`` (colours), ``web/controls.py`` (GUI).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from servoplan.web.viewer import start_viewer


def main(port: int = 8080, planner: str = "lazyprm", seed: int = 7, hold_s: float = 300.0) -> int:
    """Plan once in the viewer and play the path; keep serving ``hold_s`` seconds. Returns an exit code."""
    from servoplan.planners.api import plan
    from servoplan.planners.problem import PlanRequest

    viewer = start_viewer(port=port)
    sys.stderr.write(f"viewer: {viewer.url}\n")
    try:
        request = PlanRequest.from_json({
            "robot": "hp20d",
            "scene": viewer.scene.to_json(),
            "start": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            "goal": [0.8, 0.4, -0.2, 0.0, 0.6, 0.0],
            "planner": planner,
            "allowed_planning_time": 5.0,
            "seed": seed,
        })
        result = plan(request, events=viewer.planning)
        sys.stderr.write(f"plan: {result.status} {result.message}\n")
        if result.status != "SUCCESS":
            return 1
        duration = viewer.set_path(np.asarray(result.path))
        t0 = time.monotonic()
        while (t := time.monotonic() - t0) < duration:
            viewer.show_time(t)
            time.sleep(1 / 30)
        viewer.show_time(duration)
        time.sleep(hold_s)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        viewer.stop()


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--planner", default="lazyprm")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--hold", type=float, default=300.0, help="seconds to keep serving after playback")
    a = p.parse_args()
    sys.exit(main(a.port, a.planner, a.seed, a.hold))
