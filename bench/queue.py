"""``servoplan bench queue``: missions per minute through the real distributed queue, 1 vs 2 workers.

Needs a Redis queue and a PostgreSQL store that no other worker consumes: ``--queue-url`` and
``--database-url`` (default ``$SERVOPLAN_QUEUE_URL`` and ``$SERVOPLAN_DATABASE_URL``), e.g. the ``redis`` and
``db`` services of ``compose.yaml`` without its workers. The bench starts its own ``servoplan worker``
processes (``servoplan.bench.fanout.LocalWorkers``) and runs the same batch of missions (the default
paper-workspace mission, 2 s planning budget, seeds differ) three ways: (1) baseline, in this process's
embedded local pool with one worker process (what a single ``servoplan serve`` does, no queue, no store);
(2) through the queue with one ``servoplan worker``; (3) with two. Reports missions per minute, the ratios
(2 workers / 1 worker, queue / local) and the machine's load average beside each figure (the 2 cores are
shared). Writes ``queue_throughput.csv``, ``.png`` and ``.md`` under ``--out`` and a JSON summary on stdout.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

from servoplan.bench.report import write_report

HELP = "distributed queue: missions per minute with 1 vs 2 workers (real Redis + PostgreSQL)"
EPILOG = """examples:
  servoplan bench queue --quick --queue-url redis://127.0.0.1:6379/0 \\
      --database-url postgresql+psycopg://servoplan:servoplan@127.0.0.1:5432/servoplan   2 missions per configuration
  servoplan bench queue --missions 12 ...    the figure in docs/benchmarks.md
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the queue benchmark."""
    parser.add_argument("--missions", type=int, default=None, help="missions per configuration (default 8; quick 2)")
    parser.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2)")
    parser.add_argument("--planning-time", type=float, default=2.0, help="allowed_planning_time of each mission (s)")
    add_queue_arguments(parser)


def add_queue_arguments(parser: argparse.ArgumentParser) -> None:
    """``--queue-url`` and ``--database-url`` (defaults: ``$SERVOPLAN_QUEUE_URL``, ``$SERVOPLAN_DATABASE_URL``)."""
    parser.add_argument("--queue-url", default=os.environ.get("SERVOPLAN_QUEUE_URL"),
                        help="redis:// URL of the job queue (default $SERVOPLAN_QUEUE_URL)")
    parser.add_argument("--database-url", default=os.environ.get("SERVOPLAN_DATABASE_URL"),
                        help="the store the workers write to (default $SERVOPLAN_DATABASE_URL)")


def queue_urls(args: argparse.Namespace) -> tuple[str, str]:
    """The queue and store URLs of ``args``; ``InvalidRequest`` naming the missing one."""
    from servoplan.contract.errors import InvalidRequest

    queue_url, database_url = getattr(args, "queue_url", None), getattr(args, "database_url", None)
    if not queue_url or not str(queue_url).startswith(("redis://", "rediss://")):
        raise InvalidRequest("a redis:// URL of the job queue is needed (or set SERVOPLAN_QUEUE_URL)",
                             field="queue_url")
    if not database_url:
        raise InvalidRequest("the store's URL is needed (or set SERVOPLAN_DATABASE_URL)", field="database_url")
    return str(queue_url), str(database_url)


def _missions(n: int, planning_time: float) -> list[dict[str, Any]]:
    from servoplan.mission import default_mission

    return [{**default_mission(), "allowed_planning_time": planning_time, "seed": 3 + i} for i in range(n)]


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _local(missions: list[dict[str, Any]], advance: Any) -> tuple[float, int]:
    """Baseline: the embedded pool, one worker process; returns (wall s, missions DONE)."""
    from servoplan.service.jobs import JobManager

    pool = JobManager(workers=1, queue_size=len(missions), reserve_sync=False)
    pool.start()
    try:
        pool.wait_ready(120)
        t0 = time.perf_counter()
        tasks = [pool.submit("mission", m, job_id=f"local-{i}", budget_s=600) for i, m in enumerate(missions)]
        ok = 0
        for t in tasks:
            ok += t.future.result(timeout=900)["state"] == "DONE"
            advance()
        return time.perf_counter() - t0, ok
    finally:
        pool.shutdown()


def run(args: argparse.Namespace) -> int:
    """Run the three configurations, write the outputs, print the JSON summary."""
    from servoplan.bench import common as C
    from servoplan.bench.fanout import FanOut, LocalWorkers
    from servoplan.cli import emit_json
    from servoplan.contract.errors import InvalidRequest

    n = args.missions or (2 if args.quick else 8)
    if n < 1:
        raise InvalidRequest("at least 1", field="missions")
    try:
        counts = sorted({int(x) for x in args.workers.split(",") if x.strip()})
    except ValueError:
        raise InvalidRequest("comma-separated integers", field="workers") from None
    if not counts or counts[0] < 1 or counts[-1] > 8:
        raise InvalidRequest("worker counts between 1 and 8", field="workers")
    queue_url, database_url = queue_urls(args)
    missions = _missions(n, args.planning_time)
    out = Path(args.out)
    rows: list[dict[str, Any]] = []
    with C.progress(n * (1 + len(counts)), "bench queue") as advance:
        load0 = _load()
        wall, ok = _local(missions, advance)
        rows.append({"config": "local pool, 1 process", "workers": 1, "missions": n, "done": ok, "wall_s": wall,
                     "missions_per_min": 60.0 * n / wall, "load_before": load0, "load_after": _load()})
        with LocalWorkers(queue_url, database_url) as cluster, FanOut(queue_url, database_url) as fan:
            for w in counts:
                cluster.resize(w)
                load0 = _load()
                t0 = time.perf_counter()
                jobs = fan.run("mission", missions, budget_s=600, on_done=lambda i, job: advance(),
                               timeout_s=1800)
                wall = time.perf_counter() - t0
                done = sum(j["state"] == "DONE" for j in jobs)
                rows.append({"config": f"queue, {w} worker{'s' if w > 1 else ''}", "workers": w, "missions": n,
                             "done": done, "wall_s": wall, "missions_per_min": 60.0 * n / wall,
                             "load_before": load0, "load_after": _load()})
    by_workers = {r["workers"]: r["missions_per_min"] for r in rows[1:]}
    local = rows[0]["missions_per_min"]
    summary = {
        "missions": n, "planning_time_s": args.planning_time, "cores": os.cpu_count(),
        "local_per_min": round(local, 2),
        "queue_per_min": {str(k): round(v, 2) for k, v in by_workers.items()},
        "ratio_2_vs_1_workers": round(C.ratio(by_workers[2], by_workers[1]), 3) if {1, 2} <= set(by_workers) else None,
        "ratio_queue1_vs_local": round(C.ratio(by_workers[1], local), 3) if 1 in by_workers else None,
        "all_done": all(r["done"] == r["missions"] for r in rows),
        "load": [[r["load_before"], r["load_after"]] for r in rows],
    }
    C.write_csv(out / "queue_throughput.csv", rows)
    _plot(rows, out / "queue_throughput.png")
    table = C.markdown_table(
        ["configuration", "missions", "done", "wall (s)", "missions/min", "load avg before/after"],
        [[r["config"], r["missions"], r["done"], r["wall_s"], r["missions_per_min"],
          f"{r['load_before']:.2f} / {r['load_after']:.2f}"] for r in rows], digits=3)
    ratio = summary["ratio_2_vs_1_workers"]
    write_report(out, "queue", filename="queue_throughput.md", body=table + (
        f"\nRatio 2 workers / 1 worker: **{ratio}** (queue, 1 worker / local pool: "
        f"{summary['ratio_queue1_vs_local']}); {os.cpu_count()} cores shared with other jobs.\n"))
    emit_json(summary)
    return 0


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    from servoplan.bench import common as C

    fig, axes = C.figure(width=6.0, height=3.6)
    ax = axes[0][0]
    labels = [r["config"] for r in rows]
    values = [r["missions_per_min"] for r in rows]
    bars = ax.bar(range(len(rows)), values, color=["#888888"] + ["#3b75af"] * (len(rows) - 1))
    for b, r in zip(bars, rows, strict=True):
        ax.annotate(f"{r['missions_per_min']:.1f}\nload {r['load_after']:.1f}", (b.get_x() + b.get_width() / 2,
                    b.get_height()), ha="center", va="bottom", fontsize=8)
    ax.set_xticks(range(len(rows)), labels, fontsize=8)
    ax.set_ylabel("missions per minute")
    ax.set_title("default mission (2 s planning): queue vs local pool", fontsize=10)
    ax.set_ylim(0, max(values) * 1.3)
    C.save_figure(fig, path)
