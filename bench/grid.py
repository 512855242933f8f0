"""``servoplan bench grid``: a planner x problem grid (the comparison bench's cold configurations) fanned out over
the distributed queue, gathered back into one CSV, table and plot, against the same grid run in this process.

Each cell (problem, configuration) becomes an ordinary ``plan`` job (its plan request in, its plan result out;
``servoplan.bench.fanout``) that any ``servoplan worker`` runs; the problems and configurations come from
``servoplan.bench.compare`` (``problem_set``, ``CONFIGS``; warm/repeat configurations need one worker's roadmap
cache across cells and stay in ``servoplan bench compare``). ``--queue-url``/``--database-url`` name the
deployment's queue and store (default ``$SERVOPLAN_QUEUE_URL``/``$SERVOPLAN_DATABASE_URL``); its workers run
the cells, and ``--spawn N`` adds N ``servoplan worker`` processes on this machine. The baseline is the same
cells run one after another in this process (``--no-baseline`` skips it); the summary
reports the wall-time speed-up and whether each cell's status agrees between the two runs.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

from servoplan.bench.report import write_report

HELP = "a planner x problem grid fanned out over the job queue (vs the same grid in-process)"
EPILOG = """examples:
  servoplan bench grid --quick --spawn 2 --queue-url redis://127.0.0.1:6379/0 --database-url postgresql+psycopg://...
  servoplan bench grid --queue-url redis://redis:6379/0 --database-url postgresql+psycopg://servoplan@db/servoplan
  servoplan bench grid --robots hp20d --per-family 5 --planners lazyprm,rrtconnect --no-baseline --queue-url ...
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the grid bench."""
    from servoplan.bench.queue import add_queue_arguments

    add_queue_arguments(p)
    p.add_argument("--spawn", type=int, default=0, help="servoplan worker processes to start here (default 0)")
    p.add_argument("--robots", default="hp20d", help="comma-separated robots (default hp20d)")
    p.add_argument("--per-family", type=int, default=None, help="problems per family (default 3; quick: 1 easy)")
    p.add_argument("--planners", default="lazyprm,rrtconnect", help="cold configurations of bench compare")
    p.add_argument("--time", type=float, default=None, help="time limit per cell, s (default 2; quick 1)")
    p.add_argument("--seed", type=int, default=0, help="problem-set seed")
    p.add_argument("--no-baseline", action="store_true", help="skip the in-process run of the same grid")


def cells(args: argparse.Namespace) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The grid: ``(meta rows, plan requests)`` in the same order."""
    from servoplan.bench import common as C
    from servoplan.bench import compare
    from servoplan.contract.errors import InvalidRequest

    names = [s.strip() for s in args.planners.split(",") if s.strip()]
    for n in names:
        if n not in compare.CONFIGS or compare.CONFIGS[n][2] != "cold":
            cold = [k for k, v in compare.CONFIGS.items() if v[2] == "cold"]
            raise InvalidRequest(f"'{n}' is not a cold configuration (known: {', '.join(cold)})", field="planners")
    robots = [r.strip() for r in args.robots.split(",") if r.strip()]
    for r in robots:
        if r not in compare.FAMILIES:
            raise InvalidRequest(f"unknown robot '{r}' (known: {', '.join(compare.FAMILIES)})", field="robots")
    time_limit = args.time if args.time is not None else (1.0 if args.quick else 2.0)
    problems = compare.problem_set(robots, args.per_family or 3, args.seed, quick=args.quick)
    meta, requests = [], []
    for pi, prob in enumerate(problems):
        for label in names:
            planner, extra, _ = compare.CONFIGS[label]
            opts = C.lazy_options(**extra) if planner.startswith("lazyprm") else None
            problem = prob.request(planner, time_limit, args.seed * 1_000_003 + pi, options=opts)
            meta.append({"problem": prob.name, "robot": prob.robot, "family": prob.family, "config": label,
                         "planner": planner})
            requests.append(problem)
    return meta, requests


def _row(meta: dict[str, Any], run: Any, where: str) -> dict[str, Any]:
    return {**meta, "where": where, "status": run.status, "time_s": run.time_s, "wall_s": run.wall_s,
            "collision_checks": run.collision_checks, "path_nodes": run.path_nodes, "path_length": run.path_length}


def run(args: argparse.Namespace) -> int:
    """Fan the grid out, gather it, run the baseline, write the outputs, print the JSON summary."""
    import contextlib

    from servoplan.bench import common as C
    from servoplan.bench.fanout import FanOut, LocalWorkers, plan_job_run
    from servoplan.bench.queue import queue_urls
    from servoplan.cli import emit_json
    from servoplan.contract.errors import InvalidRequest

    queue_url, db_url = queue_urls(args)
    if not 0 <= args.spawn <= 8:
        raise InvalidRequest("between 0 and 8", field="spawn")
    C.quiet_ompl()
    meta, requests = cells(args)
    budget = max(float(r["allowed_planning_time"]) for r in requests) + 60.0
    out = Path(args.out)
    rows: list[dict[str, Any]] = []
    n = len(requests)
    local_wall = math.nan
    agree = None
    with C.progress(n * (1 if args.no_baseline else 2), "bench grid") as advance:
        with contextlib.ExitStack() as stack:
            if args.spawn:
                stack.enter_context(LocalWorkers(queue_url, db_url, args.spawn))
            workers = args.spawn or None
            fan = stack.enter_context(FanOut(queue_url, db_url))
            t0 = time.perf_counter()
            jobs = fan.run("plan", requests, budget, on_done=lambda i, job: advance(), timeout_s=n * budget)
            queue_wall = time.perf_counter() - t0
        queued_runs = [plan_job_run(job, m["config"]) for job, m in zip(jobs, meta, strict=True)]
        rows += [_row(m, r, "queue") for m, r in zip(meta, queued_runs, strict=True)]
        if not args.no_baseline:
            t0 = time.perf_counter()
            local_runs = []
            for m, req in zip(meta, requests, strict=True):
                local_runs.append(C.run_plan(req, label=m["config"]))
                advance()
            local_wall = time.perf_counter() - t0
            rows += [_row(m, r, "local") for m, r in zip(meta, local_runs, strict=True)]
            agree = sum(a.status == b.status for a, b in zip(queued_runs, local_runs, strict=True))
    C.write_csv(out / "grid_runs.csv", rows)
    summary = {
        "cells": n, "workers": workers, "queue_wall_s": round(queue_wall, 3),
        "local_wall_s": None if math.isnan(local_wall) else round(local_wall, 3),
        "speedup": None if math.isnan(local_wall) else round(C.ratio(local_wall, queue_wall), 3),
        "status_agree": agree, "queue_failed": sum(j["state"] != "DONE" for j in jobs),
        "solved_queue": sum(r.solved for r in queued_runs),
    }
    table_rows = []
    for label in dict.fromkeys(m["config"] for m in meta):
        for where in ("queue", "local"):
            sel = [r for r in rows if r["config"] == label and r["where"] == where]
            if sel:
                ok = [r for r in sel if r["status"] == "SUCCESS"]
                table_rows.append([label, where, len(sel), len(ok), C.median([r["time_s"] for r in ok]) if ok else
                                   math.nan])
    write_report(out, "grid", C.markdown_table(["config", "where", "cells", "solved", "median time (s)"],
                                                   table_rows) + (
        f"\nWall time: queue {summary['queue_wall_s']} s ({workers or 'remote'} workers), in-process "
        f"{summary['local_wall_s']} s, speed-up {summary['speedup']}; statuses agree on {agree}/{n} cells.\n"))
    _plot(rows, out / "grid.png")
    emit_json(summary)
    return 0


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    from servoplan.bench import common as C

    fig, axes = C.figure(width=6.0, height=3.6)
    ax = axes[0][0]
    labels = list(dict.fromkeys(r["config"] for r in rows))
    for k, where in enumerate(("queue", "local")):
        med = []
        for lab in labels:
            ok = [r["time_s"] for r in rows if r["config"] == lab and r["where"] == where and r["status"] == "SUCCESS"]
            med.append(C.median(ok) if ok else 0.0)
        if any(r["where"] == where for r in rows):
            ax.bar([i + (k - 0.5) * 0.38 for i in range(len(labels))], med, width=0.36, label=where)
    ax.set_xticks(range(len(labels)), labels)
    ax.set_ylabel("median planning time, solved cells (s)")
    ax.set_title("grid cells on queue workers vs in-process")
    ax.legend()
    C.save_figure(fig, path)
