"""``servoplan mission MISSION.json``: plan to a view pose, execute, servo to the reference view, recover."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from servoplan.contract.errors import EXIT_FAILED, EXIT_OK, InvalidRequest

NAME = "mission"
HELP = "run the paper's mission: Lazy PRM to a view pose, execute, IBVS to the reference view, with recovery"
EPILOG = """examples:
  servoplan mission examples/mission_paper.json               the default mission on the paper's workspace
  servoplan mission mission.json --plot out/                  also write joints.png, error.png, stages.png
  servoplan mission mission.json --out result.json            the result JSON into a file as well

exit code: 0 only when the mission ends CONVERGED, 1 otherwise, 2 on a bad mission file.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``MISSION.json`` and the options."""
    parser.add_argument("mission", metavar="MISSION.json", help="mission file (servo file + planner fields)")
    parser.add_argument("--plot", metavar="DIR", help="write PNG plots of the mission into DIR")
    parser.add_argument("--out", metavar="RESULT.json", help="also write the result JSON to this file")
    parser.add_argument("--seed", type=int, help="override the mission's seed")


def load_mission_file(path: str | Path) -> dict[str, Any]:
    """The JSON object of a mission file, or ``InvalidRequest``."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as exc:
        raise InvalidRequest(f"cannot read {p}: {exc.strerror}", field="mission") from None
    except json.JSONDecodeError as exc:
        raise InvalidRequest(f"not valid JSON: {exc.msg} (line {exc.lineno})", field="mission") from None
    if not isinstance(data, dict):
        raise InvalidRequest("a mission file must hold a JSON object", field="mission")
    return data


def plot_mission(result: Any, out_dir: str | Path) -> list[Path]:
    """Write ``joints.png`` (joint positions over mission time, stages shaded), ``error.png`` (servo corner
    error per iteration) and ``stages.png`` (wall time per stage) into ``out_dir``; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    colours = {"execute": "tab:blue", "servo": "tab:green"}
    if result.executed is not None and result.executed.shape[0] > 1:
        fig, ax = plt.subplots(figsize=(8, 4))
        t, q = result.executed_t, result.executed
        for name, i0, i1 in result.segments:
            ax.axvspan(t[i0], t[min(i1, t.size) - 1], color=colours.get(name, "grey"), alpha=0.08)
        for j in range(q.shape[1]):
            ax.plot(t, q[:, j], label=f"q{j + 1}")
        ax.set_xlabel("mission time (s): execute (blue) then servo (green)")
        ax.set_ylabel("joint position (rad)")
        ax.set_title(f"mission {result.status}, {result.recoveries} recoveries")
        ax.legend(ncol=6, fontsize=8)
        fig.tight_layout()
        paths.append(out / "joints.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    if result.servo_errors:
        fig, ax = plt.subplots(figsize=(7, 4))
        start = 0
        for k, err in enumerate(result.servo_errors):
            it = np.arange(start, start + err.size)
            ax.semilogy(it, np.maximum(err, 1e-3), label=f"servo stage {k + 1}")
            start += err.size
        ax.axhline(1.0, color="k", lw=0.8, ls="--", label="1 px")
        ax.set_xlabel("servo iteration")
        ax.set_ylabel("mean corner error (px)")
        ax.legend()
        fig.tight_layout()
        paths.append(out / "error.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    if result.stages:
        fig, ax = plt.subplots(figsize=(7, 0.5 + 0.35 * len(result.stages)))
        names = [f"{i + 1}. {s.name} ({s.status})" for i, s in enumerate(result.stages)]
        ax.barh(names, [s.time_s for s in result.stages], color="tab:purple")
        ax.invert_yaxis()
        ax.set_xlabel("wall time (s)")
        fig.tight_layout()
        paths.append(out / "stages.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def run(args: argparse.Namespace) -> int:
    """Run the mission and print the result JSON; exit 0 only for CONVERGED."""
    import ompl.util as ou

    from servoplan.cli import emit_json, progress_ticker
    from servoplan.mission import run_mission

    ou.setLogLevel(ou.LogLevel.LOG_WARN)  # OMPL's info lines go to stdout, which carries the JSON
    data = load_mission_file(args.mission)
    if args.seed is not None:
        data["seed"] = args.seed
    with progress_ticker("mission (plan, execute, servo)") as tick:
        result = run_mission(data, should_stop=tick, base_dir=Path(args.mission).resolve().parent)
    body = result.to_json()
    if args.plot:
        body["plots"] = [str(p) for p in plot_mission(result, args.plot)]
    if args.out:
        Path(args.out).write_text(json.dumps(body, indent=2) + "\n")
    emit_json(body)
    return EXIT_OK if result.status == "CONVERGED" else EXIT_FAILED
