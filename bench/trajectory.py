"""``servoplan bench trajectory``: timed trajectories on the compare bench's HP20D and UR5 problems and on MBM
problems (UR5, Panda).

Every problem is planned by the Lazy PRM (``plan()``) with ``"trajectory": {"rate_hz": RATE}``: the path is then
time-parameterised by TOPP-RA with circular blends at its corners, certified by the planner's checker, and
blends that fail fall back to stops (``servoplan.planners.trajectory``). Per robot the bench reports

- limit violations: samples with ``|qd| > v_max`` or ``|qdd| > 1.01 a_max`` on some joint (target 0);
- colliding samples and colliding inter-sample motions under an independent exact re-check (a fresh
  ``CollisionChecker`` without broad phase, every sample and every straight motion between consecutive samples
  at 0.01 rad max-norm; target 0);
- blended (every corner blended) vs fallback (one corner or more became a stop) trajectories;
- the duration against ``robot.sim.time_parameterize`` (rest-to-rest trapezoids, stopping at every waypoint,
  sampled at the same rate) on the same path, same limits, same process (median ratio; target <= 0.7);
- the time to parameterise and certify (median, ms).

Outputs under ``--out``: ``trajectory_runs.csv``, ``trajectory.csv`` (per robot), ``trajectory.md``,
``trajectory.png`` (duration ratios per robot).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.bench import common as C
from servoplan.bench.report import write_report

HELP = "timed trajectories (TOPP-RA + certified blends) vs rest-to-rest trapezoids on compare and MBM problems"
EPILOG = """examples:
  servoplan bench trajectory --quick        one problem per family and MBM scenario subset
  servoplan bench trajectory                5 per compare family, 2 per MBM scenario
"""

#: sampling rate of the trajectories (Hz)
RATE = 100.0
#: compare bench families per robot
FAMILIES = {"hp20d": ("easy", "narrow", "cluttered", "paper"), "ur5": ("easy", "narrow", "cluttered")}
#: acceleration tolerance of the violation count (the issue's a_max x 1.01)
ACC_TOL = 1.01
#: step (rad, max-norm) of the independent re-check between samples
RECHECK_STEP = 0.01


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options (``--quick`` and ``--out`` come from ``servoplan bench``)."""
    p.add_argument("--per-family", type=int, default=5, help="compare problems per robot and family (default 5)")
    p.add_argument("--per-scenario", type=int, default=2, help="MBM problems per robot and scenario (default 2)")
    p.add_argument("--time", type=float, default=5.0, help="planning time limit per problem, s (default 5)")
    p.add_argument("--seed", type=int, default=0, help="problem seed (default 0)")
    p.add_argument("--rate", type=float, default=RATE, help=f"trajectory rate, Hz (default {RATE:g})")
    p.add_argument("--robots", default="hp20d,ur5,panda",
                   help="comma-separated robots: hp20d, ur5 (compare and MBM), panda (MBM); default all three")


def _problems(args: argparse.Namespace) -> list[tuple[str, str, str, dict[str, Any], Path | None]]:
    """(robot, set, name, problem JSON, base dir) for the compare and MBM problems."""
    from servoplan.bench import mbm

    out: list[tuple[str, str, str, dict[str, Any], Path | None]] = []
    robots = _robots(args.robots)
    per = 1 if args.quick else args.per_family
    for robot, fams in FAMILIES.items():
        if robot not in robots:
            continue
        for prob in C.arm_problem_set(robot, per, seed=args.seed, families=fams):
            out.append((robot, "compare", prob.name, prob.request("lazyprm", args.time, seed=args.seed), None))
    root = mbm.default_mbm_dir()
    scenarios = ("table_pick", "bookshelf_small") if args.quick else mbm.SCENARIOS
    for robot in (r for r in mbm.ROBOTS if r in robots):
        for scenario in scenarios:
            for pid in mbm.problem_ids(root, robot, scenario, 1 if args.quick else args.per_scenario, args.seed):
                data, base = mbm.load_problem(root, robot, scenario, pid)
                data = {**data, **mbm.planner_fields("lazyprm", args.time, args.seed)}
                out.append((robot, f"mbm/{scenario}", pid, data, base))
    return out


def _robots(value: str) -> list[str]:
    from servoplan.contract.errors import InvalidRequest

    names = [r.strip() for r in str(value).split(",") if r.strip()]
    bad = [r for r in names if r not in ("hp20d", "ur5", "panda")]
    if bad or not names:
        raise InvalidRequest(f"unknown robot {bad[0] if bad else value!r} (hp20d, ur5, panda)", field="robots")
    return names


def _violations(traj: Any) -> int:
    qd_bad = np.any(np.abs(traj.qd) > traj.velocity_limit * (1 + 1e-9), axis=1)
    qdd_bad = np.any(np.abs(traj.qdd) > traj.acceleration_limit * ACC_TOL, axis=1)
    return int(np.count_nonzero(qd_bad | qdd_bad))


def _recheck(plain: Any, Q: np.ndarray) -> tuple[int, int]:
    """(colliding samples, colliding inter-sample motions) under the plain exact checker."""
    bad_samples = sum(not plain.is_valid(q) for q in Q)
    bad_motions = sum(not plain.check_motion(a, b, RECHECK_STEP) for a, b in zip(Q[:-1], Q[1:], strict=True))
    return int(bad_samples), int(bad_motions)


def run(args: argparse.Namespace) -> int:
    """Plan, time-parameterise, re-check, compare against the trapezoids; write the outputs."""
    from servoplan.cli import emit_json
    from servoplan.planners.api import RoadmapCache, plan
    from servoplan.planners.problem import PlanRequest
    from servoplan.planners.trajectory import check_rate
    from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions
    from servoplan.robot.sim import time_parameterize

    C.quiet_ompl()
    rate = check_rate(args.rate, "rate")
    problems = _problems(args)
    rows: list[dict[str, Any]] = []
    with C.progress(len(problems), "trajectory") as advance:
        for robot, pset, name, data, base in problems:
            req = PlanRequest.from_json({**data, "trajectory": {"rate_hz": rate}}, base_dir=base)
            res = plan(req, cache=RoadmapCache())
            row: dict[str, Any] = {"robot": robot, "set": pset, "problem": name, "status": res.status}
            if res.success and res.trajectory is not None:
                tr = res.trajectory
                P = np.asarray(res.path, dtype=float)
                t0 = time.perf_counter()
                base_traj = time_parameterize(P, tr.velocity_limit, tr.acceleration_limit, 1.0 / rate)
                trap_s = time.perf_counter() - t0
                plain = CollisionChecker(req.robot, req.scene, CollisionOptions(broad_phase=False),
                                         base_dir=req.base_dir)
                bad_s, bad_m = _recheck(plain, tr.q)
                row.update(
                    waypoints=int(P.shape[0]), samples=int(tr.t.size), duration_s=tr.duration,
                    trapezoid_s=base_traj.duration, ratio=C.ratio(tr.duration, base_traj.duration),
                    violations=_violations(tr), colliding_samples=bad_s, colliding_motions=bad_m,
                    blended=tr.blended, fallback=tr.fallback_reason is not None, stops=len(tr.stops),
                    max_deviation=tr.max_deviation, certified=tr.certified, param_ms=1e3 * tr.time_s,
                    trapezoid_ms=1e3 * trap_s,
                    max_qd_ratio=float(np.max(np.abs(tr.qd) / tr.velocity_limit)),
                    max_qdd_ratio=float(np.max(np.abs(tr.qdd) / tr.acceleration_limit)))
            rows.append(row)
            advance()
    summary = _summary(rows)
    out = Path(args.out)
    C.write_csv(out / "trajectory_runs.csv", rows)
    C.write_csv(out / "trajectory.csv", summary)
    _plot(rows, out)
    table = C.markdown_table(
        ["robot", "problems", "timed", "limit violations", "colliding samples", "colliding motions", "blended",
         "fallback", "no corner", "median duration / trapezoids", "p90 ratio", "interior waypoints (mean)",
         "paths with >= 2 corners", "their median ratio", "median param+certify (ms)"],
        [[s["robot"], s["problems"], s["timed"], s["violations"], s["colliding_samples"], s["colliding_motions"],
          s["blended"], s["fallback"], s["no_corner"], s["median_ratio"], s["p90_ratio"], s["interior_waypoints"],
          s["paths_2_corners"], s["median_ratio_2_corners"], s["median_param_ms"]] for s in summary], digits=3)
    met = all(s["violations"] == 0 and s["colliding_samples"] == 0 and s["colliding_motions"] == 0 for s in summary)
    note = (f"\nRate {rate:g} Hz. Duration ratio: TOPP-RA with certified blends against `robot.sim.time_parameterize`"
            " (synchronised rest-to-rest trapezoids, a stop at every waypoint) on the same path and limits, same "
            "process; target <= 0.7 (median). A stop costs about v_max / a_max (0.4 s with the default limits) "
            "against a perfect blend, so the gain is bounded by the number of corners: two segments of 0.6 s "
            "cruise each take 2 x (0.6 + 0.4) = 2.0 s with a stop and at best 1.6 s without (0.8); a path with "
            "no interior waypoint (*no corner*: a straight shortcut) cannot gain at all (both are the time-optimal "
            "rest-to-rest motion on one segment). Blends stay within 0.5 rad (L2) of their corner."
            " Violations: samples with |qd| > v_max or |qdd| > 1.01 a_max."
            " Re-check: a fresh exact checker (no broad phase), every sample and every inter-sample motion at "
            f"{RECHECK_STEP} rad.\n")
    write_report(out, "trajectory", table + "\n" + note)
    emit_json({"bench": "trajectory", "rate_hz": rate, "targets_met": met,
               "robots": {s["robot"]: s for s in summary}})
    return 0 if met else 1


def _summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for robot in dict.fromkeys(r["robot"] for r in rows):
        sel = [r for r in rows if r["robot"] == robot]
        timed = [r for r in sel if "ratio" in r]
        ratios = [r["ratio"] for r in timed]
        multi = [r["ratio"] for r in timed if r["waypoints"] > 2]
        two = [r["ratio"] for r in timed if r["waypoints"] > 3]
        out.append({
            "robot": robot, "problems": len(sel), "timed": len(timed),
            "violations": sum(r["violations"] for r in timed),
            "colliding_samples": sum(r["colliding_samples"] for r in timed),
            "colliding_motions": sum(r["colliding_motions"] for r in timed),
            "blended": sum(bool(r["blended"]) and not r["fallback"] for r in timed),
            "fallback": sum(bool(r["fallback"]) for r in timed),
            "no_corner": sum(r["waypoints"] <= 2 for r in timed),
            "median_ratio": C.median(ratios) if ratios else float("nan"),
            "p90_ratio": C.percentile(ratios, 90) if ratios else float("nan"),
            "median_ratio_with_corners": C.median(multi) if multi else float("nan"),
            "paths_2_corners": len(two),
            "median_ratio_2_corners": C.median(two) if two else float("nan"),
            "interior_waypoints": C.mean(r["waypoints"] - 2 for r in timed) if timed else float("nan"),
            "median_param_ms": C.median(r["param_ms"] for r in timed) if timed else float("nan"),
            "max_qd_ratio": max((r["max_qd_ratio"] for r in timed), default=float("nan")),
            "max_qdd_ratio": max((r["max_qdd_ratio"] for r in timed), default=float("nan")),
        })
    return out


def _plot(rows: list[dict[str, Any]], out: Path) -> None:
    robots = list(dict.fromkeys(r["robot"] for r in rows))
    fig, axes = C.figure()
    ax = axes[0][0]
    data = [[r["ratio"] for r in rows if r["robot"] == robot and "ratio" in r] or [float("nan")] for robot in robots]
    ax.boxplot(data, tick_labels=robots)
    ax.axhline(0.7, color="tab:red", linestyle="--", label="target 0.7")
    ax.set_ylabel("duration / rest-to-rest trapezoids")
    ax.set_title("timed trajectories (TOPP-RA, certified blends)")
    ax.legend()
    C.save_figure(fig, out / "trajectory.png")
