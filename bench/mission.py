"""``servoplan bench mission``: seeded random missions (start, target pose, obstacle layout) end to end.

Each mission: a random collision-free start configuration of the HP20D, a random target box (size, position
and yaw) on the paper's table (redrawn while no collision-free configuration reaches its reference view: such
a mission cannot succeed and ``run_mission`` ends it at once with ``NO_IK_SOLUTION``), a random layout of
0.2 m cube stacks beside the table and, in some missions, a ball hanging over the table that occludes part of
the view sphere. Every ``--disturb-every``-th mission
moves the target box after a few servo iterations (a forced loss of the field of view), so that the
recovery path is exercised at scale. Recorded per mission: final status, corner error, stage times
(plan, execute, servo, recover), recoveries, and an independent re-check of everything the arm executed
(every sample and every straight segment between samples at 0.01 rad) against the scene in effect.

Baselines, in the same process: the same first planning query (start -> chosen view configuration) solved by
OMPL's RRTConnect through the same checker, and the paper's reported 15 s for a 6-DOF Lazy PRM query.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Obstacle, Pose, Scene, TargetBox, paper_workspace

log = logging.getLogger(__name__)

HELP = "random plan -> execute -> servo missions with recovery: success rate, stage times, recoveries"
EPILOG = """examples:
  servoplan bench mission --quick                 5 missions (a smoke test)
  servoplan bench mission                         100 missions with SIFT + tracking features
  servoplan bench mission --missions 200 --features truth   control only (ground-truth corners)
"""

#: the paper's 6-DOF Lazy PRM planning time (section 4: "in a 6 DOF environment it does so in 15 s")
PAPER_6D_PLAN_S = 15.0

_TABLE_TOP = 0.6  # paper_workspace(): table top at z = 0.575 + 0.025


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Bench options (``--quick`` and ``--out`` are added by ``servoplan bench``)."""
    parser.add_argument("--missions", type=int, default=None, help="number of missions (default 100; --quick: 5)")
    parser.add_argument("--seed", type=int, default=2022, help="base seed (mission i uses seed + i)")
    parser.add_argument("--features", choices=["sift", "track", "truth"], default="track",
                        help="servo features (default track = SIFT + tracking)")
    parser.add_argument("--disturb-every", type=int, default=4,
                        help="move the target mid-servo in every N-th mission (0: never; default 4)")
    parser.add_argument("--max-iterations", type=int, default=600, help="servo iterations per servo stage")
    parser.add_argument("--max-minutes", type=float, default=None,
                        help="start no new mission after this many minutes (the summary says how many ran)")


def _table_scene() -> list[Obstacle]:
    return [ob for ob in paper_workspace().obstacles if ob.name.startswith("table")]


def random_target(rng: np.random.Generator, avoid: np.ndarray | None = None, min_shift: float = 0.0) -> TargetBox:
    """A target box on the paper's table: size, position and yaw drawn from ``rng``."""
    size = [float(rng.uniform(0.22, 0.34)), float(rng.uniform(0.15, 0.24)), float(rng.uniform(0.08, 0.15))]
    for _ in range(200):
        xy = np.array([rng.uniform(1.05, 1.55), rng.uniform(-0.4, 0.4)])
        if avoid is None or np.linalg.norm(xy - avoid[:2]) >= min_shift:
            break
    yaw = float(rng.uniform(-1.0, 1.0))
    return TargetBox(size=size, pose=Pose(xyz=[float(xy[0]), float(xy[1]), _TABLE_TOP + size[2] / 2],
                                          rpy=[0.0, 0.0, yaw]))


def random_layout(rng: np.random.Generator, target: TargetBox) -> list[Obstacle]:
    """Random cube stacks beside the table and, half of the time, a ball over the table (a partial occluder)."""
    obstacles = _table_scene()
    edge = 0.2
    n_stacks = int(rng.integers(1, 4))
    placed: list[np.ndarray] = []
    for s in range(n_stacks):
        for _ in range(50):
            x = float(rng.uniform(0.6, 1.6))
            y = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.75, 1.1))
            if all(np.hypot(x - p[0], y - p[1]) > 0.3 for p in placed):
                break
        placed.append(np.array([x, y]))
        height = int(rng.integers(1, 5))
        for k in range(height):
            obstacles.append(Obstacle(name=f"stack{s}_{k}", shape="box", size=[edge, edge, edge],
                                      pose=Pose(xyz=[x, y, edge / 2 + k * edge])))
    if rng.random() < 0.5:
        centre = target.top_face_matrix()[:3, 3]
        ang = float(rng.uniform(-math.pi, math.pi))
        r = float(rng.uniform(0.25, 0.4))
        xyz = centre + np.array([r * math.cos(ang), r * math.sin(ang), float(rng.uniform(0.3, 0.5))])
        obstacles.append(Obstacle(name="ball", shape="sphere", radius=float(rng.uniform(0.04, 0.08)),
                                  pose=Pose(xyz=[float(v) for v in xyz])))
    return obstacles


def random_mission(index: int, seed: int, features: str, disturb: bool, max_iterations: int) -> dict[str, Any]:
    """The JSON of random mission ``index`` (deterministic in ``seed + index``)."""
    from servoplan.mission import _reference_in_target, reference_reachable

    rng = np.random.default_rng(seed + index)
    robot = load_robot("hp20d")
    height = float(rng.uniform(0.35, 0.5))
    reference = _reference_in_target({"height": height})
    rejected = 0
    while True:  # a mission whose reference view no collision-free configuration reaches cannot succeed
        target = random_target(rng)
        scene = Scene(obstacles=random_layout(rng, target), target=target, floor=paper_workspace().floor)
        checker = CollisionChecker(robot, scene)
        if reference_reachable(robot, scene, checker, reference, rng).success:
            break
        rejected += 1
    lo, hi = robot.lower, robot.upper
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    for _ in range(1000):
        q = rng.uniform(mid - 0.7 * half, mid + 0.7 * half)
        if checker.is_valid(q):
            break
    data: dict[str, Any] = {
        "robot": "hp20d",
        "scene": scene.to_json(),
        "start": [float(v) for v in q],
        "desired": {"height": height},
        "interaction": "mean",
        "gain": {"adaptive": [4.0, 0.4, 30.0]},
        "camera": {"width": 640, "height": 480, "fx": 600, "fy": 600, "rate_hz": 30, "noise_sigma": 2.0},
        "features": features,
        "max_iterations": max_iterations,
        "seed": int(seed + index),
        "planner": "lazyprm",
        "allowed_planning_time": 5.0,
        "max_recoveries": 3,
    }
    if disturb:
        for _ in range(100):
            moved = random_target(rng, avoid=np.asarray(target.pose.xyz), min_shift=0.35)
            moved = TargetBox(size=target.size, pose=Pose(xyz=[moved.pose.xyz[0], moved.pose.xyz[1],
                                                               target.pose.xyz[2]], rpy=moved.pose.rpy))
            moved_scene = scene.model_copy(update={"target": moved})
            if reference_reachable(robot, moved_scene, CollisionChecker(robot, moved_scene), reference, rng).success:
                break
        data["disturbance"] = {"after_iterations": int(rng.integers(8, 20)),
                               "target_pose": moved.pose.model_dump(mode="json")}
    data["_rejected_targets"] = rejected
    return data


def recheck_executed(result: Any, robot: Any, step: float = 0.01) -> tuple[bool, int]:
    """Re-check every executed sample and straight segment against the scene in effect: (collision-free, checks)."""
    checkers: dict[str, CollisionChecker] = {}
    ok = True
    checks = 0
    if result.executed is None:
        return True, 0
    for (_, i0, i1), scene in zip(result.segments, result.segment_scenes, strict=True):
        chk = checkers.setdefault(scene.digest(), CollisionChecker(robot, scene))
        Q = result.executed[i0:i1]
        valid = chk.is_valid_batch(Q)
        checks += Q.shape[0]
        ok &= bool(np.all(valid))
        for a, b in zip(Q[:-1], Q[1:], strict=True):
            mc = chk.first_collision(a, b, step)
            checks += mc.checks
            ok &= mc.valid
    return ok, checks


def _baseline_plan(data: dict[str, Any], result: Any) -> float | None:
    """Planning time (s, the planner's ``stats.time_s``) of OMPL RRTConnect on the mission's first query
    (start -> the first chosen view configuration), or None when it fails."""
    if not result.views:
        return None
    from servoplan.planners.api import plan
    from servoplan.planners.problem import PlanRequest

    req = PlanRequest.from_json({"robot": data["robot"], "scene": data["scene"], "start": data["start"],
                                 "goal": [float(v) for v in result.views[0].q], "planner": "rrtconnect",
                                 "allowed_planning_time": 5.0, "seed": data["seed"]})
    res = plan(req)
    return float(res.stats.get("time_s", float("nan"))) if res.status == "SUCCESS" else None


FIELDS = ["mission", "seed", "disturbed", "status", "converged", "final_error_px", "recoveries",
          "needed_recovery", "first_servo_status", "iterations", "plan_s", "execute_s", "servo_s", "recover_s",
          "free_space_s", "time_s", "executed_motion_s", "path_nodes", "view_extra_height", "view_tilt_deg",
          "collision_free", "recheck_checks", "lazyprm_plan_s", "rrtconnect_plan_s", "obstacles", "rejected_targets"]


def _row(i: int, data: dict[str, Any], result: Any, robot: Any) -> dict[str, Any]:
    from servoplan.mission import MissionResult

    assert isinstance(result, MissionResult)
    free, checks = recheck_executed(result, robot)
    servos = [s for s in result.stages if s.name == "servo"]
    plans = [s for s in result.stages if s.name == "plan"]
    first_servo = servos[0].status if servos else ""
    disturbed = "disturbance" in data
    needed = result.recoveries > 0
    body = result.to_json()
    return {
        "mission": i,
        "seed": data["seed"],
        "disturbed": int(disturbed),
        "status": result.status,
        "converged": int(result.converged and result.final_error_px < 1.0),
        "final_error_px": round(result.final_error_px, 4) if math.isfinite(result.final_error_px) else "",
        "recoveries": result.recoveries,
        "needed_recovery": int(needed),
        "first_servo_status": first_servo,
        "iterations": result.iterations,
        "plan_s": round(result.stage_time("plan"), 4),
        "execute_s": round(result.stage_time("execute"), 4),
        "servo_s": round(result.stage_time("servo"), 4),
        "recover_s": round(result.stage_time("recover"), 4),
        "free_space_s": round(result.free_space_s, 4),
        "time_s": round(result.time_s, 4),
        "executed_motion_s": round(body["trajectory"]["execute_duration_s"], 3),
        "path_nodes": plans[0].info.get("path_nodes", "") if plans else "",
        "view_extra_height": result.views[0].extra_height if result.views else "",
        "view_tilt_deg": result.views[0].tilt_deg if result.views else "",
        "collision_free": int(free),
        "recheck_checks": checks,
        "lazyprm_plan_s": round(plans[0].info["plan_s"], 4) if plans and "plan_s" in plans[0].info else "",
        "rrtconnect_plan_s": "",
        "obstacles": len(data["scene"]["obstacles"]),
    }


def _plots(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, ax = plt.subplots(figsize=(7, 4))
    keys = ["plan_s", "execute_s", "servo_s", "recover_s"]
    data = [[r[k] for r in rows if r[k] > 0] or [0.0] for k in keys]
    ax.boxplot(data, tick_labels=["plan", "execute", "servo", "recover"])
    ax.set_yscale("log")
    ax.set_ylabel("wall time per mission (s)")
    ax.axhline(PAPER_6D_PLAN_S, color="r", ls="--", lw=0.8, label="paper: 15 s per 6-DOF plan")
    ax.legend()
    ax.set_title(f"mission stage times ({len(rows)} missions)")
    fig.tight_layout()
    paths.append(out / "mission_stages.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    direct = sum(1 for r in rows if r["converged"] and not r["needed_recovery"])
    recovered = sum(1 for r in rows if r["converged"] and r["needed_recovery"])
    failed_rec = sum(1 for r in rows if not r["converged"] and r["needed_recovery"])
    failed = sum(1 for r in rows if not r["converged"] and not r["needed_recovery"])
    ax.bar(["converged\n(no recovery)", "converged\nafter recovery", "failed after\nrecovery", "failed"],
           [direct, recovered, failed_rec, failed], color=["tab:green", "tab:olive", "tab:orange", "tab:red"])
    ax.set_ylabel("missions")
    ax.set_title("mission outcomes")
    fig.tight_layout()
    paths.append(out / "mission_outcomes.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    errs = [r["final_error_px"] for r in rows if r["final_error_px"] != ""]
    if errs:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.hist(errs, bins=20, color="tab:blue")
        ax.axvline(1.0, color="k", ls="--", lw=0.8, label="1 px")
        ax.set_xlabel("final mean corner error (px)")
        ax.set_ylabel("missions")
        ax.legend()
        fig.tight_layout()
        paths.append(out / "mission_error.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def _median(values: list[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate figures of the bench (also the JSON summary on stdout)."""
    n = len(rows)
    conv = sum(r["converged"] for r in rows)
    needed = [r for r in rows if r["needed_recovery"]]
    plan_s = [r["plan_s"] for r in rows if r["plan_s"] > 0]
    free = [r["plan_s"] + r["execute_s"] for r in rows if r["plan_s"] > 0]
    pairs = [(r["lazyprm_plan_s"], r["rrtconnect_plan_s"]) for r in rows
             if r["rrtconnect_plan_s"] != "" and r["lazyprm_plan_s"] != ""]
    rrt = [b for _, b in pairs]
    ours_for_rrt = [a for a, _ in pairs]
    return {
        "bench": "mission",
        "missions": n,
        "success_rate": conv / n if n else float("nan"),
        "converged": conv,
        "success_without_recovery": sum(1 for r in rows if r["converged"] and not r["needed_recovery"]) / n if n
        else float("nan"),
        "needed_recovery": len(needed),
        "recovered": sum(r["converged"] for r in needed),
        "disturbed": sum(r["disturbed"] for r in rows),
        "rejected_targets": sum(r.get("rejected_targets", 0) for r in rows),
        "collision_free": sum(r["collision_free"] for r in rows),
        "median_plan_s": _median(plan_s),
        "median_free_space_s": _median(free),
        "median_execute_s": _median([r["execute_s"] for r in rows if r["execute_s"] > 0]),
        "median_servo_s": _median([r["servo_s"] for r in rows if r["servo_s"] > 0]),
        "median_recover_s": _median([r["recover_s"] for r in rows if r["recover_s"] > 0]),
        "median_executed_motion_s": _median([r["executed_motion_s"] for r in rows if r["executed_motion_s"] > 0]),
        "paper_plan_s": PAPER_6D_PLAN_S,
        "free_space_vs_paper_ratio": _median(free) / PAPER_6D_PLAN_S if free else float("nan"),
        "median_rrtconnect_first_query_s": _median(rrt),
        "median_lazyprm_first_query_s": _median(ours_for_rrt),
        "lazyprm_vs_rrtconnect_ratio": _median(ours_for_rrt) / _median(rrt) if rrt else float("nan"),
        "median_lazyprm_plan_s": _median([r["lazyprm_plan_s"] for r in rows if r["lazyprm_plan_s"] != ""]),
        "lazyprm_vs_paper_ratio": _median([r["lazyprm_plan_s"] for r in rows if r["lazyprm_plan_s"] != ""])
        / PAPER_6D_PLAN_S,
        "statuses": {s: sum(1 for r in rows if r["status"] == s) for s in sorted({r["status"] for r in rows})},
    }


def _markdown(summary: dict[str, Any], args: argparse.Namespace) -> str:
    s = summary
    pct = 100.0 * s["success_rate"]
    lines = [
        "## Mission: plan -> execute -> servo -> recover",
        "",
        f"`servoplan bench mission{' --quick' if args.quick else ''}` — {s['missions']} seeded random missions "
        f"({s['wall_s'] / 60:.1f} min wall) "
        f"(seed {args.seed}, features `{args.features}`, target moved mid-servo in every {args.disturb_every}-th).",
        "",
        "| figure | value |",
        "|---|---|",
        f"| missions at the reference view (< 1 px) | {s['converged']} / {s['missions']} ({pct:.1f} %) |",
        f"| ... without any recovery | {100 * s['success_without_recovery']:.1f} % |",
        f"| missions that needed recovery / recovered | {s['needed_recovery']} / {s['recovered']} |",
        f"| missions with a forced FOV loss (target moved) | {s['disturbed']} |",
        f"| random targets redrawn (reference view out of reach) | {s['rejected_targets']} |",
        f"| executed trajectories re-checked collision-free | {s['collision_free']} / {s['missions']} |",
        f"| median plan stage (reference IK + view selection + Lazy PRM) | {s['median_plan_s']:.3f} s |",
        f"| median Lazy PRM planning time, first query | {s['median_lazyprm_plan_s']:.3f} s "
        f"= {100 * s['lazyprm_vs_paper_ratio']:.2f} % of the paper's 15 s |",
        f"| median plan + execute (free-space part) | {s['median_free_space_s']:.3f} s "
        f"= {100 * s['free_space_vs_paper_ratio']:.2f} % of the paper's 15 s |",
        f"| median executed motion (simulated) | {s['median_executed_motion_s']:.2f} s |",
        f"| median servo stage (wall) | {s['median_servo_s']:.2f} s |",
        f"| median recover stage (wall) | {s['median_recover_s']:.3f} s |",
        f"| baseline: OMPL RRTConnect on the same first queries (median) | "
        f"{s['median_rrtconnect_first_query_s']:.3f} s vs Lazy PRM {s['median_lazyprm_first_query_s']:.3f} s "
        f"(ratio {s['lazyprm_vs_rrtconnect_ratio']:.2f}) |",
        f"| final statuses | {', '.join(f'{k}: {v}' for k, v in s['statuses'].items())} |",
        "",
        "Plots: `mission_stages.png`, `mission_outcomes.png`, `mission_error.png`; rows: `mission.csv`.",
        "",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the missions, write CSV, plots and ``mission.md`` under ``args.out``, print the JSON summary."""
    import ompl.util as ou
    from rich.progress import Progress

    from servoplan.mission import run_mission

    ou.setLogLevel(ou.LogLevel.LOG_WARN)  # OMPL's info lines go to stdout, which carries the JSON summary

    n = args.missions if args.missions is not None else (5 if args.quick else 100)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot("hp20d")
    rows: list[dict[str, Any]] = []
    from rich.console import Console

    t_start = time.perf_counter()
    fh = open(out / "mission.csv", "w", newline="")  # noqa: SIM115 - rows are flushed as missions finish
    writer = csv.DictWriter(fh, fieldnames=FIELDS)
    writer.writeheader()
    with fh, Progress(console=Console(file=sys.stderr), transient=False) as progress:
        task = progress.add_task("missions", total=n)
        for i in range(n):
            if args.max_minutes is not None and time.perf_counter() - t_start > 60.0 * args.max_minutes:
                log.warning("time budget of %.1f min used up after %d missions", args.max_minutes, i)
                break
            disturb = args.disturb_every > 0 and i % args.disturb_every == args.disturb_every - 1
            data = random_mission(i, args.seed, args.features, disturb, args.max_iterations)
            rejected = data.pop("_rejected_targets")
            result = run_mission(data)
            row = _row(i, data, result, robot)
            rrt = _baseline_plan(data, result)
            row["rrtconnect_plan_s"] = round(rrt, 4) if rrt is not None else ""
            row["rejected_targets"] = rejected
            rows.append(row)
            writer.writerow(row)
            fh.flush()
            log.info("mission %d: %s after %d recoveries", i, result.status, result.recoveries)
            progress.update(task, advance=1, description=f"missions ({sum(r['converged'] for r in rows)} ok)")
    summary = summarize(rows)
    summary["requested"] = n
    summary["wall_s"] = time.perf_counter() - t_start
    summary["plots"] = [str(p) for p in _plots(rows, out)]
    (out / "mission.md").write_text(_markdown(summary, args))
    summary["csv"] = str(out / "mission.csv")
    sys.stdout.write(json.dumps(summary) + "\n")
    return 0
