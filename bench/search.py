"""``servoplan bench search``: the Lazy PRM's graph search, scipy's Dijkstra against A* (``planner_options.search``).

On the compare bench's problems (``compare.problem_set``: seeded HP20D problems in the ``easy``, ``narrow``,
``cluttered`` and ``paper`` families, UR5 in the first three), each problem is planned cold with the default options
twice in the same process, once per search, interleaved (``dijkstra`` first on even problems, ``astar`` first on odd
ones), ``--repeats`` times each; a run's row keeps the median of its repeats. Both searches return shortest paths
under the same edge costs, so the runs see the same candidates unless costs tie; the row records whether the
returned path and the check count were identical.

Per run: the searches made, the nodes they settled (Dijkstra settles every node reachable from the start; A* stops
when the goal is settled), the time spent searching (``stats_s.search``) and the whole query's time.

Paired searches (``_paired``): one more cold query per problem in which every search the planner makes is run by
both algorithms on the same roadmap state (the search matrix synced first, so neither pays for it), alternating
which goes first; the planner continues with Dijkstra's answer. This compares the searches alone, search by search.

Outputs under ``--out``: ``search.csv`` (one row per problem and search), ``search_paired.csv`` (one row per paired
search) and ``search.md``.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.bench import common as C
from servoplan.bench import report
from servoplan.bench.compare import problem_set

HELP = "Lazy PRM graph search: scipy's Dijkstra vs A* (time, settled nodes) on the compare bench's problems"
EPILOG = """examples:
  servoplan bench search                      5 problems per family (HP20D: 4 families, UR5: 3), 3 repeats
  servoplan bench search --per-family 10 --repeats 5
"""

SEARCHES = ("dijkstra", "astar")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The bench's options."""
    p.add_argument("--robots", default="hp20d,ur5", help="comma-separated robots (default hp20d,ur5)")
    p.add_argument("--per-family", type=int, default=5, help="problems per family (default 5; --quick: 1)")
    p.add_argument("--repeats", type=int, default=3, help="runs per problem and search (median kept; default 3)")
    p.add_argument("--time", type=float, default=5.0, help="time limit per query in seconds (default 5)")
    p.add_argument("--seed", type=int, default=0, help="problem-set seed (default 0)")


def _one(problem: C.BenchProblem, search: str, seed: int, time_limit: float) -> dict[str, Any]:
    """One cold query through ``plan()``; the planner's own counters are read from its cache entry."""
    from servoplan.planners.api import RoadmapCache, plan
    from servoplan.planners.problem import PlanRequest

    request = PlanRequest.from_json(problem.request("lazyprm", time_limit, seed, options={"search": search}))
    cache = RoadmapCache()
    res = plan(request, cache=cache)
    entry = cache.planner(request)
    stats = entry.planner.stats if entry is not None else None
    extra = stats.extra if stats is not None else {}
    return {
        "status": res.status,
        "time_ms": 1e3 * float(res.stats["time_s"]),
        "search_ms": 1e3 * float(stats.search_s) if stats is not None else float("nan"),
        "searches": int(extra.get("searches", 0)),
        "expanded": int(extra.get("expanded_nodes", 0)),
        "checks": int(res.stats["collision_checks"]),
        "roadmap_nodes": int(res.stats.get("roadmap_nodes", 0)),
        "path": None if res.path is None else np.asarray(res.path, dtype=float),
        "length": float(res.stats.get("path_length", float("nan"))),
    }


def _paired(problem: C.BenchProblem, seed: int, time_limit: float) -> list[dict[str, Any]]:
    """Every search of one cold query run by both algorithms on the same roadmap state (see the module docstring)."""
    from scipy.sparse import csr_matrix

    from servoplan.planners.api import plan
    from servoplan.planners.lazy_prm.engine import LazyPRMEngine
    from servoplan.planners.lazy_prm.search import astar, dijkstra, path_cost
    from servoplan.planners.problem import PlanRequest

    out: list[dict[str, Any]] = []
    original = LazyPRMEngine.search

    def both(self: LazyPRMEngine, s: int, t: int, ptc: Any) -> tuple[list[int] | None, bool]:
        g = self.roadmap
        g.sparse(csr_matrix)  # sync the kept matrix outside the timings
        timed = {}
        for name in (("dijkstra", "astar") if len(out) % 2 == 0 else ("astar", "dijkstra")):
            fn = dijkstra if name == "dijkstra" else astar
            t0 = time.perf_counter()
            res = fn(g, s, t)
            timed[name] = (time.perf_counter() - t0, res)
        (td, d), (ta, a) = timed["dijkstra"], timed["astar"]
        out.append({"robot": problem.robot, "family": problem.family, "problem": problem.name, "search": len(out),
                    "roadmap_nodes": g.n, "dijkstra_us": 1e6 * td, "astar_us": 1e6 * ta,
                    "dijkstra_settled": d.expanded, "astar_settled": a.expanded,
                    "equal_cost": (d.path is None) == (a.path is None) and (
                        d.path is None or abs(path_cost(g, d.path) - path_cost(g, a.path)) <= 1e-9 * max(
                            1.0, path_cost(g, d.path)))})
        self.last_dist = d.dist
        return d.path, False

    LazyPRMEngine.search = both  # type: ignore[method-assign]
    try:
        plan(PlanRequest.from_json(problem.request("lazyprm", time_limit, seed)))
    finally:
        LazyPRMEngine.search = original  # type: ignore[method-assign]
    return out


def run(args: argparse.Namespace) -> int:
    """Run the bench and write ``search.csv`` and ``search.md``."""
    C.quiet_ompl()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robots = [r.strip() for r in args.robots.split(",") if r.strip()]
    problems = problem_set(robots, args.per_family, args.seed, quick=args.quick)
    repeats = 1 if args.quick else max(1, int(args.repeats))
    speed = [C.machine_speed()]
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    paired: list[dict[str, Any]] = []
    with C.progress(len(problems), "search") as advance:
        for i, prob in enumerate(problems):
            order = SEARCHES if i % 2 == 0 else SEARCHES[::-1]
            runs: dict[str, list[dict[str, Any]]] = {s: [] for s in SEARCHES}
            for _ in range(repeats):
                for search in order:
                    runs[search].append(_one(prob, search, i, args.time))
            first = {s: runs[s][0] for s in SEARCHES}
            same_path = (first["dijkstra"]["path"] is not None and first["astar"]["path"] is not None
                         and np.array_equal(first["dijkstra"]["path"], first["astar"]["path"]))
            for search in SEARCHES:
                rs = runs[search]
                rows.append({
                    "robot": prob.robot, "family": prob.family, "problem": prob.name, "search": search,
                    "status": rs[0]["status"],
                    "time_ms": statistics.median(r["time_ms"] for r in rs),
                    "search_ms": statistics.median(r["search_ms"] for r in rs),
                    "searches": rs[0]["searches"], "expanded": rs[0]["expanded"],
                    "expanded_per_search": rs[0]["expanded"] / max(1, rs[0]["searches"]),
                    "search_us_per_search": 1e3 * statistics.median(r["search_ms"] for r in rs)
                    / max(1, rs[0]["searches"]),
                    "roadmap_nodes": rs[0]["roadmap_nodes"], "checks": rs[0]["checks"],
                    "path_length": rs[0]["length"], "same_path": same_path,
                    "same_checks": first["dijkstra"]["checks"] == first["astar"]["checks"],
                })
            paired += _paired(prob, i, args.time)
            advance()
    speed.append(C.machine_speed())
    elapsed = time.perf_counter() - t0
    C.write_csv(out / "search.csv", rows)
    C.write_csv(out / "search_paired.csv", paired)
    md = _markdown(rows, paired, robots, args, repeats, speed, elapsed)
    report.write_report(out, "search", md, summary=report.first_table(md))
    return 0


def _markdown(rows: list[dict[str, Any]], paired: list[dict[str, Any]], robots: list[str], args: argparse.Namespace,
              repeats: int, speed: list[float], elapsed: float) -> str:
    headers = ["robot", "search", "runs", "success", "median searches / query", "median settled / search",
               "median search time / search (us)", "median search time / query (ms)", "median query time (ms)"]
    body = []
    ratios = []
    for robot in robots:
        per = {}
        for search in SEARCHES:
            rs = [r for r in rows if r["robot"] == robot and r["search"] == search]
            if not rs:
                continue
            per[search] = rs
            body.append([robot, search, len(rs), f"{100 * sum(r['status'] == 'SUCCESS' for r in rs) / len(rs):.0f} %",
                         statistics.median(r["searches"] for r in rs),
                         statistics.median(r["expanded_per_search"] for r in rs),
                         statistics.median(r["search_us_per_search"] for r in rs),
                         statistics.median(r["search_ms"] for r in rs),
                         statistics.median(r["time_ms"] for r in rs)])
        if len(per) == 2:
            pairs = list(zip(per["dijkstra"], per["astar"], strict=True))
            ratios.append([robot,
                           statistics.median(a["search_ms"] / d["search_ms"] for d, a in pairs if d["search_ms"] > 0),
                           statistics.median(a["time_ms"] / d["time_ms"] for d, a in pairs if d["time_ms"] > 0),
                           statistics.median(a["expanded_per_search"] / d["expanded_per_search"] for d, a in pairs
                                             if d["expanded_per_search"] > 0),
                           f"{sum(d['same_path'] for d, _ in pairs)} / {len(pairs)}",
                           f"{sum(d['same_checks'] for d, _ in pairs)} / {len(pairs)}"])
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    cmd = (f"servoplan bench search --robots {','.join(robots)} --per-family {args.per_family} "
           f"--repeats {repeats} --time {args.time:g} --seed {args.seed}" + (" --quick" if args.quick else ""))
    lines = [
        "# Lazy PRM graph search: Dijkstra vs A*",
        "",
        f"Command: `{cmd}`. Machine: {platform.machine()}, {platform.python_implementation()} "
        f"{platform.python_version()}; pure-Python loop speed {speed} s (before, after). Run {when}, "
        f"{elapsed:.0f} s in all.",
        "",
        "Cold queries with the default options through `plan()`, both searches in one process, interleaved; a row's "
        "time is the median of its repeats. *Settled* counts the nodes each search took off its queue: scipy's "
        "Dijkstra settles every node reachable from the start, A* (heuristic: the metric distance to the goal, "
        "admissible) stops at the goal.",
        "",
        C.markdown_table(headers, body),
        "",
        "A* / Dijkstra per problem (medians of the ratios); identical path and identical check count per problem "
        "(check counts can differ with equal paths: the unchecked neighbours checked with a candidate, "
        "`node_neighbourhood`, are ranked by their cost from the start, which A* knows only for the nodes it "
        "reached):",
        "",
        C.markdown_table(["robot", "search time", "query time", "settled / search", "same path", "same checks"],
                         ratios),
        "",
        "Paired: every search of one more cold query per problem run by both on the same roadmap state (medians over "
        "the searches; the planner continues with Dijkstra's answer):",
        "",
        C.markdown_table(["robot", "searches", "Dijkstra (us)", "A* (us)", "A* / Dijkstra", "Dijkstra settled",
                          "A* settled", "equal cost"], [
            [robot, len(ps), statistics.median(p["dijkstra_us"] for p in ps),
             statistics.median(p["astar_us"] for p in ps),
             statistics.median(p["astar_us"] / p["dijkstra_us"] for p in ps),
             statistics.median(p["dijkstra_settled"] for p in ps), statistics.median(p["astar_settled"] for p in ps),
             f"{sum(p['equal_cost'] for p in ps)} / {len(ps)}"]
            for robot in robots if (ps := [p for p in paired if p["robot"] == robot])]),
        "",
    ]
    return "\n".join(lines)
