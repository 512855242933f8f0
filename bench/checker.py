"""``servoplan bench checker``: collision-check cost per configuration: the default sphere checker, the exact
broad-phase checker and the plain all-pairs reference.

For HP20D and UR5 in the paper workspace: µs per configuration for free and colliding configurations
separately, single calls (``is_valid``) and batches (``is_valid_batch`` on 2 threads, and the 1-thread loop),
for the default broad-phase checker and the plain all-pairs ``computeCollisions`` reference, measured in the
same process and interleaved (each repetition times every variant once; the median repetition is reported).
Also the cost per interpolated point of ``first_collision`` and the number of disagreements between the two
checkers on every sampled configuration (≥ 20 000 per robot; plus near-boundary configurations).

The sphere checker (``SphereCollisionChecker``, ``default_checker(kind="spheres")``) runs as ``spheres`` beside them,
with its disagreements. Then the MotionBenchMaker section: the HP20D in the paper workspace and the MBM UR5 and Panda
in their seven scenarios (``bench.spheres.run_case``: MBM-style and near-contact configurations, batches of 256, CPU
µs per configuration of the sphere checker against the exact checker in the same process, its kernel alone, the share
it settles without coal, disagreements and false "free"s); ``--no-mbm`` skips it.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.bench.report import first_table, write_report
from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions, boundary_configurations
from servoplan.robot.checking.spheres import SphereCollisionChecker
from servoplan.robot.model import load_robot
from servoplan.robot.scene import paper_workspace

HELP = "collision-checker micro-benchmark: µs per configuration, broad phase vs all pairs, HP20D and UR5"
EPILOG = """examples:
  servoplan bench checker --quick          2 000 configurations per robot, 3 repetitions (~20 s)
  servoplan bench checker                  20 000 configurations per robot, 7 repetitions
  nice -n 10 servoplan bench checker --out /tmp/bench

writes checker.csv, checker.png and checker.md under --out; prints a JSON summary on stdout.
"""

log = logging.getLogger(__name__)

#: the issue's targets, µs per free configuration
TARGETS = {"hp20d_single": 10.0, "ur5_single": 15.0, "batch_2_threads": 5.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--configs``, ``--reps``, ``--timed``, ``--seed``, ``--robots``."""
    parser.add_argument("--configs", type=int, default=None,
                        help="configurations per robot for the disagreement count (default 20000; quick 2000)")
    parser.add_argument("--timed", type=int, default=None,
                        help="free and colliding configurations timed per variant (default 3000; quick 600)")
    parser.add_argument("--reps", type=int, default=None, help="interleaved repetitions (default 7; quick 3)")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed")
    parser.add_argument("--robots", default="hp20d,ur5", help="comma-separated robots (default hp20d,ur5)")
    parser.add_argument("--no-mbm", action="store_true",
                        help="skip the sphere-stage section on the HP20D and the MBM UR5 and Panda")


def _per_config_us(fn: Callable[[], Any], n: int) -> tuple[float, float]:
    """(wall, CPU) µs per configuration of one call of ``fn``; CPU = this process's CPU time (all threads)."""
    c0, t0 = time.process_time(), time.perf_counter()
    fn()
    t1, c1 = time.perf_counter(), time.process_time()
    n = max(n, 1)
    return (t1 - t0) / n * 1e6, (c1 - c0) / n * 1e6


def _loop(checker: CollisionChecker, Q: np.ndarray) -> Callable[[], Any]:
    def run() -> None:
        f = checker.is_valid
        for q in Q:
            f(q)

    return run


def _batches(checker: CollisionChecker, Q: np.ndarray, size: int = 256) -> None:
    """``is_valid_batch`` over Q in batches of ``size`` (the planner's batch sizes)."""
    for a in range(0, Q.shape[0], size):
        checker.is_valid_batch(Q[a:a + size])


def _motions(checker: CollisionChecker, pairs: list[tuple[np.ndarray, np.ndarray]]) -> Callable[[], Any]:
    def run() -> None:
        for a, b in pairs:
            checker.first_collision(a, b, 0.01)

    return run


def _boundary(ref: CollisionChecker, rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` configurations within ~2e-4 rad of a collision boundary (bisection between free and colliding)."""
    return boundary_configurations(ref, rng, n, bisections=14)


def bench_robot(name: str, n_configs: int, n_timed: int, reps: int, seed: int, advance: Callable[[int], None]
                ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Time every variant on one robot; returns CSV rows and a summary."""
    robot = load_robot(name)
    scene = paper_workspace()
    rng = np.random.default_rng(seed)
    broad = CollisionChecker(robot, scene)
    auto2 = CollisionChecker(robot, scene, CollisionOptions(threads=2, batch_mode="auto"))
    pool2 = CollisionChecker(robot, scene, CollisionOptions(threads=2, batch_mode="pool"))
    tree2 = CollisionChecker(robot, scene, CollisionOptions(threads=2, batch_mode="tree_pool"))
    plain = CollisionChecker(robot, scene, CollisionOptions(broad_phase=False, threads=1))
    plain2 = CollisionChecker(robot, scene, CollisionOptions(broad_phase=False, threads=2, batch_mode="pool"))
    unmerged = CollisionChecker(robot, scene, CollisionOptions(merge_boxes=False))
    spheres = SphereCollisionChecker(robot, scene)
    Q = robot.random_configurations(rng, n_configs)
    ref = plain.is_valid_batch(Q)
    near = _boundary(plain, rng, max(200, n_configs // 20))
    ref_near = plain.is_valid_batch(near)
    advance(1)
    # disagreements: every configuration, single and batched, plus near-boundary ones
    single = np.array([broad.is_valid(q) for q in Q])
    batch = broad.is_valid_batch(Q)
    dis = {
        "single": int(np.sum(single != ref)),
        "batch": int(np.sum(batch != ref)),
        "near_boundary": int(np.sum(broad.is_valid_batch(near) != ref_near)),
        "unmerged_boxes": int(np.sum(unmerged.is_valid_batch(Q) != ref)),
        "spheres_batch": int(np.sum(spheres.is_valid_batch(Q) != ref)),
        "spheres_near_boundary": int(np.sum(spheres.is_valid_batch(near) != ref_near)),
    }
    advance(1)
    free = Q[ref][:n_timed]
    coll = Q[~ref][:n_timed]
    d = 0.2 * (robot.upper - robot.lower) / np.max(robot.upper - robot.lower)
    starts = free[: max(20, n_timed // 30)]
    ends = np.clip(starts + rng.uniform(-1, 1, starts.shape) * d, robot.lower, robot.upper)
    motion_pairs = list(zip(starts, ends, strict=True))
    variants: dict[tuple[str, str, int, str], Callable[[], Any]] = {}
    for state, S in (("free", free), ("colliding", coll)):
        if len(S) == 0:
            continue
        variants[("single", "broad", 1, state)] = _loop(broad, S)
        variants[("single", "plain", 1, state)] = _loop(plain, S)
        variants[("batch", "broad", 1, state)] = lambda S=S: broad.is_valid_batch(S)
        variants[("batch", "broad_auto", 2, state)] = lambda S=S: auto2.is_valid_batch(S)
        variants[("batch", "broad_pool", 2, state)] = lambda S=S: pool2.is_valid_batch(S)
        variants[("batch", "broad_tree_pool", 2, state)] = lambda S=S: tree2.is_valid_batch(S)
        variants[("batch", "plain", 2, state)] = lambda S=S: plain2.is_valid_batch(S)
        variants[("single", "broad_unmerged", 1, state)] = _loop(unmerged, S)
        variants[("single", "spheres", 1, state)] = _loop(spheres, S)
        variants[("batch", "spheres", 1, state)] = lambda S=S: _batches(spheres, S)
        variants[("batch", "broad_256", 1, state)] = lambda S=S: _batches(broad, S)
    sizes = {k: (len(free) if k[3] == "free" else len(coll)) for k in variants}
    times: dict[tuple[str, str, int, str], list[float]] = {k: [] for k in variants}
    cpu: dict[tuple[str, str, int, str], list[float]] = {k: [] for k in variants}
    motion_us: dict[str, list[float]] = {"broad": [], "plain": [], "spheres": []}
    motion_cpu: dict[str, list[float]] = {"broad": [], "plain": [], "spheres": []}
    for _ in range(reps):
        for key, fn in variants.items():
            wall, cpu_us = _per_config_us(fn, sizes[key])
            times[key].append(wall)
            cpu[key].append(cpu_us)
        for label, chk in (("broad", broad), ("plain", plain), ("spheres", spheres)):
            chk.reset_counters()
            c0, t0 = time.process_time(), time.perf_counter()
            _motions(chk, motion_pairs)()
            n_pts = max(chk.counters.configs, 1)
            motion_us[label].append((time.perf_counter() - t0) / n_pts * 1e6)
            motion_cpu[label].append((time.process_time() - c0) / n_pts * 1e6)
        advance(1)
    rows: list[dict[str, Any]] = []
    med = {k: statistics.median(v) for k, v in times.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpu.items()}
    for key, v in times.items():
        mode, method, threads, state = key
        base = med_cpu.get(("single", "plain", 1, state))
        rows.append({
            "robot": name, "mode": mode, "method": method, "threads": threads, "state": state,
            "us_per_config": round(med[key], 3), "us_min": round(min(v), 3), "us_max": round(max(v), 3),
            "cpu_us_per_config": round(med_cpu[key], 3), "cpu_us_min": round(min(cpu[key]), 3),
            "n_timed": sizes[key], "reps": reps,
            "cpu_speedup_vs_plain_single": round(base / med_cpu[key], 2) if base else math.nan,
        })
    for label, v in motion_us.items():
        rows.append({
            "robot": name, "mode": "motion", "method": label, "threads": 1, "state": "mixed",
            "us_per_config": round(statistics.median(v), 3), "us_min": round(min(v), 3), "us_max": round(max(v), 3),
            "cpu_us_per_config": round(statistics.median(motion_cpu[label]), 3),
            "cpu_us_min": round(min(motion_cpu[label]), 3),
            "n_timed": len(motion_pairs), "reps": reps, "cpu_speedup_vs_plain_single": math.nan,
        })
    summary = {
        "configs": int(n_configs), "near_boundary_configs": int(len(near)), "free_fraction": float(ref.mean()),
        "disagreements": dis, "manager": broad.manager_name,
        "checked_pairs": {"broad": len(broad.checked_pairs), "unmerged": len(unmerged.checked_pairs)},
        "us_per_config": {f"{m}/{meth}/{t}t/{s}": round(med[(m, meth, t, s)], 3) for (m, meth, t, s) in med},
        "cpu_us_per_config": {f"{m}/{meth}/{t}t/{s}": round(med_cpu[(m, meth, t, s)], 3)
                              for (m, meth, t, s) in med_cpu},
        "motion_us_per_point": {k: round(statistics.median(v), 3) for k, v in motion_us.items()},
        "motion_cpu_us_per_point": {k: round(statistics.median(v), 3) for k, v in motion_cpu.items()},
        "batch_backend_auto": auto2.batch_backend,
    }
    free_single = med_cpu.get(("single", "broad", 1, "free"), math.nan)
    summary["cpu_ratio_plain_over_broad_free_single"] = round(
        med_cpu.get(("single", "plain", 1, "free"), math.nan) / free_single, 2)
    return rows, summary


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = list(dict.fromkeys(r["robot"] for r in rows))
    labels = [("single", "broad", 1), ("single", "plain", 1), ("batch", "broad", 1), ("batch", "broad_auto", 2),
              ("batch", "broad_pool", 2), ("batch", "broad_tree_pool", 2), ("batch", "plain", 2)]
    names = ["single\nbroad", "single\nplain", "batch\nloop (default)", "batch\nauto", "pool\n2t",
             "tree pool\n2t", "plain pool\n2t"]
    fig, axes = plt.subplots(1, len(robots), figsize=(6.4 * len(robots), 4.4), squeeze=False)
    for ax, robot in zip(axes[0], robots, strict=True):
        x = np.arange(len(labels))
        for j, state in enumerate(("free", "colliding")):
            cpu_v, wall_v = [], []
            for mode, method, threads in labels:
                hit = [r for r in rows if (r["robot"], r["mode"], r["method"], r["threads"], r["state"])
                       == (robot, mode, method, threads, state)]
                cpu_v.append(hit[0]["cpu_us_per_config"] if hit else np.nan)
                wall_v.append(hit[0]["us_per_config"] if hit else np.nan)
            off = (j - 0.5) * 0.38
            ax.bar(x + off, cpu_v, width=0.38, label=f"{state}: CPU")
            ax.plot(x + off, wall_v, "k.", ms=6, label="wall (shared machine)" if j == 0 else None)
        ax.set_xticks(x, names, fontsize=8)
        ax.set_yscale("log")
        ax.set_ylabel("µs per configuration (CPU, all threads)")
        ax.set_title(f"{robot} in the paper workspace")
        target = TARGETS["hp20d_single"] if robot == "hp20d" else TARGETS["ur5_single"]
        ax.axhline(target, color="k", lw=0.8, ls="--", label=f"single target {target:g} µs")
        ax.axhline(TARGETS["batch_2_threads"], color="grey", lw=0.8, ls=":", label="batch target 5 µs")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _markdown(rows: list[dict[str, Any]], summaries: dict[str, Any], meta: dict[str, Any]) -> str:
    lines = [
        "### Collision checker: µs per configuration (median of interleaved repetitions)",
        "",
        f"{meta['machine']}; {meta['reps']} repetitions; load average {meta['load_start']} at the start,"
        f" {meta['load_end']} at the end (2 cores shared with other jobs). **CPU** = this process's CPU time per",
        "configuration (robust to the shared machine; for 2 threads it sums both), **wall** = elapsed time.",
        "Free/colliding = the plain checker's verdict on uniform samples within the joint limits, paper workspace",
        "(table, 4 legs, two cube stacks, target box, floor).",
        "",
        "| robot | state | single broad CPU (wall) | single plain CPU (wall) | plain/broad | batch loop (default)"
        " CPU (wall) | batch auto wall (CPU) | pool 2t wall (CPU) | tree pool 2t wall (CPU) | plain pool 2t wall (CPU)"
        " | disagreements |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for robot, s in summaries.items():
        u, c = s["us_per_config"], s["cpu_us_per_config"]
        for state in ("free", "colliding"):
            k_sb, k_sp = f"single/broad/1t/{state}", f"single/plain/1t/{state}"
            k_b1, k_auto, k_p2 = f"batch/broad/1t/{state}", f"batch/broad_auto/2t/{state}", f"batch/plain/2t/{state}"
            k_pool, k_tree = f"batch/broad_pool/2t/{state}", f"batch/broad_tree_pool/2t/{state}"
            dis = s["disagreements"]

            def both(k: str, u=u, c=c) -> str:
                return f"{u.get(k, math.nan):.2f} ({c.get(k, math.nan):.2f})"

            lines.append(
                f"| {robot} | {state} | {c.get(k_sb, math.nan):.2f} ({u.get(k_sb, math.nan):.2f}) | "
                f"{c.get(k_sp, math.nan):.2f} ({u.get(k_sp, math.nan):.2f}) | "
                f"{c.get(k_sp, math.nan) / c.get(k_sb, math.nan):.1f}x | "
                f"{c.get(k_b1, math.nan):.2f} ({u.get(k_b1, math.nan):.2f}) | {both(k_auto)} | "
                f"{both(k_pool)} | {both(k_tree)} | {both(k_p2)} | "
                f"{dis['single'] + dis['batch']} / {2 * s['configs']} (+{dis['near_boundary']} / "
                f"{s['near_boundary_configs']} near contact) |"
            )
    lines += [
        "",
        "Motion checks (`first_collision`, 0.01 rad max-norm step), CPU µs per interpolated point: "
        + ", ".join(f"{r} broad {s['motion_cpu_us_per_point']['broad']:.2f} / plain "
                    f"{s['motion_cpu_us_per_point']['plain']:.2f}" for r, s in summaries.items()) + ".",
        "`batch loop` = `is_valid_batch` with the default options; `batch auto` = `batch_mode=\"auto\"` (2 threads"
        " allowed), which measured and kept: "
        + ", ".join(f"{r} {s['batch_backend_auto']}" for r, s in summaries.items())
        + ". Pool CPU sums both threads (incl. OpenMP spinning); on an idle 2-core machine a pool's wall time would"
        " be about half its CPU.",
        f"Targets: ≤ {TARGETS['hp20d_single']:g} µs (HP20D) and ≤ {TARGETS['ur5_single']:g} µs (UR5) per free "
        f"configuration single-threaded, ≤ {TARGETS['batch_2_threads']:g} µs batched on 2 threads.",
        "",
        "#### The sphere checker (opt-in, `SERVOPLAN_CHECKER=spheres`) on the same configurations",
        "",
        "CPU µs per configuration; `batch` = `is_valid_batch` in batches of 256 (the Lazy PRM's sizes); ratio = the "
        "exact broad-phase checker's batch time over the sphere checker's.",
        "",
        "| robot | state | spheres single | spheres batch | exact batch | ratio | disagreements (near contact) |",
        "|---|---|---|---|---|---|---|",
    ]
    for robot, s in summaries.items():
        c, dis = s["cpu_us_per_config"], s["disagreements"]
        for state in ("free", "colliding"):
            sb, eb = c.get(f"batch/spheres/1t/{state}", math.nan), c.get(f"batch/broad_256/1t/{state}", math.nan)
            lines.append(f"| {robot} | {state} | {c.get(f'single/spheres/1t/{state}', math.nan):.2f} | {sb:.2f} | "
                         f"{eb:.2f} | {eb / sb:.1f}x | {dis['spheres_batch']} / {s['configs']} "
                         f"({dis['spheres_near_boundary']} / {s['near_boundary_configs']}) |")
    lines += ["", "Motion checks with the sphere checker, CPU µs per interpolated point: "
              + ", ".join(f"{r} {s['motion_cpu_us_per_point']['spheres']:.2f}" for r, s in summaries.items()) + ".",
              ""]
    return "\n".join(lines)


def mbm_section(args: argparse.Namespace, quick: bool, advance: Callable[[int], None]) -> tuple[str, list[Any]]:
    """The sphere checker against the exact checker on the HP20D (paper workspace) and the MBM UR5 and Panda
    (``bench.spheres.run_case``, every scenario); markdown and the per-case rows."""
    from servoplan.bench.mbm import SCENARIOS
    from servoplan.bench.spheres import TARGET_RATIO, TARGET_US, cases, mbm_dir, run_case

    n_total = args.configs or (2000 if quick else 20_000)
    reps = args.reps or (3 if quick else 5)
    scenarios = list(SCENARIOS[:2]) if quick else list(SCENARIOS)
    mbm = mbm_dir(None)
    robots = ["hp20d"] + (["ur5", "panda"] if mbm is not None else [])
    todo = cases(robots, mbm, scenarios, args.seed)
    per_robot: dict[str, int] = {}
    for c in todo:
        per_robot[c["robot"]] = per_robot.get(c["robot"], 0) + 1
    rng = np.random.default_rng(args.seed)
    rows = []
    for c in todo:
        rows.append(run_case(c, max(10, n_total // per_robot[c["robot"]]), 0.1, 256, reps, rng))
        advance(1)
    lines = ["#### Sphere checker vs exact checker: HP20D and the MotionBenchMaker UR5 and Panda", "",
             f"{n_total} configurations per robot (MBM-style draws, 10 % within 1e-6 rad of contact), split over "
             "its scenarios; batches of 256; CPU µs per "
             f"configuration, median of {reps} interleaved repetitions. Targets: ≤ {TARGET_US} µs and ≥ "
             f"{TARGET_RATIO:.0f}x. *false free* = configurations the spheres of every pair clear that coal calls "
             "colliding; *settled* = configurations the spheres decide without coal (cleared, or proven colliding "
             "by the inner spheres).", "",
             "| robot | configs | exact µs | spheres µs | kernel µs | ratio | settled by spheres | disagreements |"
             " false free |", "|---|---|---|---|---|---|---|---|---|"]
    for rb in per_robot:
        rr = [r for r in rows if r["robot"] == rb]
        w = np.array([r["configs"] for r in rr], dtype=float)
        ex = float(np.average([r["exact_us"] for r in rr], weights=w))
        sp = float(np.average([r["spheres_us"] for r in rr], weights=w))
        kn = float(np.average([r["kernel_us"] for r in rr], weights=w))
        st = float(np.average([r["settled_by_spheres"] for r in rr], weights=w))
        lines.append(f"| {rb} | {int(w.sum())} | {ex:.2f} | {sp:.2f} | {kn:.2f} | {ex / sp:.1f}x | {st:.0%} | "
                     f"{sum(r['disagreements'] for r in rr)} | {sum(r['false_free'] for r in rr)} |")
    if mbm is None:
        lines += ["", "MBM data not found (bench/data/mbm): the UR5 and Panda rows were skipped."]
    lines += ["", "Per case:", "", "| robot | scene | configs | free | exact µs | spheres µs | kernel µs | ratio |"
              " settled | disagreements | false free |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['robot']} | {r['scene']} | {r['configs']} | {r['valid_share']:.0%} | {r['exact_us']:.2f} "
                     f"| {r['spheres_us']:.2f} | {r['kernel_us']:.2f} | {r['ratio']:.1f}x | "
                     f"{r['settled_by_spheres']:.0%} | {r['disagreements']} | {r['false_free']} |")
    return "\n".join(lines) + "\n", rows


def _load() -> str:
    try:
        return "/".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, write ``checker.csv|png|md`` under ``args.out``, print a JSON summary."""
    from rich.console import Console
    from rich.progress import Progress

    quick = bool(getattr(args, "quick", False))
    n_configs = args.configs or (2000 if quick else 20_000)
    n_timed = args.timed or (600 if quick else 3000)
    reps = args.reps or (3 if quick else 7)
    robots = [r.strip() for r in str(args.robots).split(",") if r.strip()]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    summaries: dict[str, Any] = {}
    load_start = _load()
    mbm_md, mbm_rows = "", []
    with Progress(transient=True, console=Console(stderr=True)) as progress:
        task = progress.add_task("checker bench", total=len(robots) * (reps + 2) + (0 if args.no_mbm else 15))
        for name in robots:
            progress.update(task, description=f"checker bench: {name}")
            r, s = bench_robot(name, n_configs, n_timed, reps, args.seed, lambda k: progress.advance(task, k))
            rows += r
            summaries[name] = s
        if not args.no_mbm:
            progress.update(task, description="checker bench: spheres on HP20D and MBM")
            mbm_md, mbm_rows = mbm_section(args, quick, lambda k: progress.advance(task, k))
    meta = {"machine": f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}",
            "reps": reps, "quick": quick, "load_start": load_start, "load_end": _load()}
    fields = list(rows[0].keys()) if rows else []
    csv_path = out / "checker.csv"
    with csv_path.open("w") as fh:
        fh.write(",".join(fields) + "\n")
        for row in rows:
            fh.write(",".join(str(row[f]) for f in fields) + "\n")
    _plot(rows, out / "checker.png")
    md = _markdown(rows, summaries, meta) + ("\n" + mbm_md if mbm_md else "")
    files = [str(csv_path), str(out / "checker.png"), str(out / "checker.md")]
    if mbm_rows:
        from servoplan.bench.common import write_csv
        from servoplan.bench.spheres import _plot as spheres_plot

        write_csv(out / "checker_spheres.csv", mbm_rows)
        spheres_plot(mbm_rows, out / "checker_spheres.png")
        md += "\n![sphere checker vs exact](checker_spheres.png)\n"
        files += [str(out / "checker_spheres.csv"), str(out / "checker_spheres.png")]
    write_report(out, "checker", md, summary=first_table(md))
    met = {}  # single-threaded targets on CPU time (robust to a shared machine), the batch target on wall time
    if "hp20d" in summaries:
        met["hp20d_single_free"] = summaries["hp20d"]["cpu_us_per_config"]["single/broad/1t/free"] <= TARGETS[
            "hp20d_single"]
    if "ur5" in summaries:
        met["ur5_single_free"] = summaries["ur5"]["cpu_us_per_config"]["single/broad/1t/free"] <= TARGETS[
            "ur5_single"]
    met["batch_free_2_threads"] = all(  # best 2-thread back-end, wall time
        min(s["us_per_config"].get(f"batch/{m}/2t/free", math.inf) for m in ("broad_auto", "broad_pool",
                                                                               "broad_tree_pool"))
        <= TARGETS["batch_2_threads"] for s in summaries.values()
    )
    met["batch_free_default"] = all(  # the default batch path (loop), CPU time
        s["cpu_us_per_config"].get("batch/broad/1t/free", math.inf) <= TARGETS["batch_2_threads"]
        for s in summaries.values()
    )
    met["zero_disagreements"] = all(sum(s["disagreements"].values()) == 0 for s in summaries.values()) and all(
        r["disagreements"] == 0 and r["false_free"] == 0 for r in mbm_rows)
    spheres = [{k: r[k] for k in ("robot", "scene", "configs", "exact_us", "spheres_us", "kernel_us", "ratio",
                                  "settled_by_spheres", "disagreements", "false_free")} for r in mbm_rows]
    sys.stdout.write(json.dumps({"bench": "checker", "meta": meta, "robots": summaries, "targets": TARGETS,
                                 "met": met, "spheres": spheres, "files": files}) + "\n")
    return 0
