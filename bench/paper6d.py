"""``servoplan bench 6d``: the paper's HP20D Lazy PRM experiment (section 3.1.2, Figs. 9-11).

40 runs x initial nodes n in [200, 300, 400, 500, 700, 1000, 3000] of the paper's query in
``paper_workspace()`` (start beside the cube stack, goal = camera 0.4 m above the target box; see
``common.paper6d_problem``). Recorded per run: planning time (roadmap construction included), path nodes,
collision-checker calls, time per stage. Each run is capped by ``--time``. The baseline, in the same
process on the same seeds, is the plain Bohlin-Kavraki lazy PRM (``lazyprm_plain``).

Outputs under ``--out``: ``paper6d.csv``, ``paper6d_fig9.png`` (time and path nodes), ``paper6d_fig10.png``
(collision calls), ``paper6d_fig11.png`` (time per stage), ``paper6d.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from servoplan.bench import common as C
from servoplan.bench.report import write_report

HELP = "the paper's HP20D Lazy PRM experiment (Figs. 9-11): 40 runs x initial nodes"
EPILOG = """examples:
  servoplan bench 6d                    40 runs x n [200,300,400,500,700,1000,3000]
  servoplan bench 6d --quick            2 runs x n [200, 500]
  servoplan bench 6d --runs 10 --time 2 --no-baseline
"""

NODES = (200, 300, 400, 500, 700, 1000, 3000)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the 6-D bench."""
    p.add_argument("--runs", type=int, default=None, help="runs per node count (default 40; --quick: 2)")
    p.add_argument("--time", type=float, default=5.0, help="time cap per run in seconds (default 5)")
    p.add_argument("--seed", type=int, default=0, help="base seed (run r uses seed + r)")
    p.add_argument("--problem-seed", type=int, default=0, help="seed that picks the start configuration")
    p.add_argument("--k", type=int, default=None, help="max connections per node (default: the planner's)")
    p.add_argument("--simplify", action="store_true",
                   help="shortcut the returned paths (default: off, the paper counts the planner's raw path nodes)")
    p.add_argument("--replot", action="store_true", help="only redraw the PNGs from an existing paper6d.csv")
    p.add_argument("--no-baseline", action="store_true", help="skip the plain lazy PRM baseline")


def run(args: argparse.Namespace) -> int:
    """Run the experiment, write CSV/PNG/markdown under ``args.out``, print the JSON summary."""
    from servoplan.cli import emit_json

    C.quiet_ompl()
    out = Path(args.out)
    ns = (200, 500) if args.quick else NODES
    runs = args.runs or (2 if args.quick else 40)
    if getattr(args, "replot", False):
        rows0 = C.read_csv(out / "paper6d.csv")
        _plots(rows0, out, tuple(sorted({int(r["initial_nodes"]) for r in rows0})))
        return 0
    problem = C.paper6d_problem(args.problem_seed)
    planners = ["lazyprm"] + ([] if args.no_baseline else ["lazyprm_plain"])
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    with C.progress(len(planners) * len(ns) * runs, "bench 6d") as advance:
        for planner in planners:
            for n in ns:
                for r in range(runs):
                    opts = C.lazy_options(initial_nodes=n, max_nearest_neighbors=args.k)
                    res = C.run_plan(problem.request(planner, args.time, seed=args.seed + r, options=opts,
                                                     simplify=args.simplify),
                                     label=planner)
                    row: dict[str, Any] = {
                        "planner": planner, "initial_nodes": n, "run": r, "status": res.status,
                        "time_s": res.time_s, "wall_s": res.wall_s, "path_nodes": res.path_nodes,
                        "raw_path_nodes": res.extra.get("raw_path_nodes", ""),
                        "collision_checks": res.collision_checks, "path_length": res.path_length,
                    }
                    row.update({f"stage_{s}_s": t for s, t in res.stages_s.items()})
                    rows.append(row)
                    advance()
    elapsed = time.perf_counter() - t0
    C.write_csv(out / "paper6d.csv", rows)
    _plots(rows, out, ns)
    summary = _summary(rows, ns, runs, elapsed, args, problem)
    write_report(out, "paper6d", _markdown(rows, ns, summary), summary=summary_table(rows, ns))
    emit_json(summary)
    return 0


def _sel(rows: list[dict[str, Any]], planner: str, n: int | None, key: str) -> list[float]:
    return [float(r[key]) for r in rows if r["planner"] == planner and (n is None or r["initial_nodes"] == n)
            and r["status"] == "SUCCESS" and r.get(key, "") != ""]


def _plots(rows: list[dict[str, Any]], out: Path, ns: tuple[int, ...]) -> None:
    planners = [p for p in ("lazyprm", "lazyprm_plain") if any(r["planner"] == p for r in rows)]
    nodes_key = "raw_path_nodes" if any(r.get("raw_path_nodes", "") != "" for r in rows) else "path_nodes"
    fig, ax = C.figure(2, 1, width=5.6)
    C.errorbar_series(ax[0][0], ns, {p: [_sel(rows, p, n, "time_s") for n in ns] for p in planners},
                      "planning time (ms)", "initial nodes", "Lazy PRM HP20D: overall time", scale=1e3,
                      logy=True)
    C.errorbar_series(ax[0][1], ns, {p: [_sel(rows, p, n, nodes_key) for n in ns] for p in planners},
                      "path nodes", "initial nodes", "Lazy PRM HP20D: nodes of the solution path")
    C.save_figure(fig, out / "paper6d_fig9.png")
    fig, ax = C.figure(1, 1, width=6.0)
    C.errorbar_series(ax[0][0], ns, {p: [_sel(rows, p, n, "collision_checks") for n in ns] for p in planners},
                      "collision-checker calls", "initial nodes", "Lazy PRM HP20D: collision calls")
    C.save_figure(fig, out / "paper6d_fig10.png")
    stages = C.stage_names(rows)
    fig, ax = C.figure(1, 1, width=6.0)
    C.stacked_bars(ax[0][0], ns, {s: [C.mean(_sel(rows, "lazyprm", n, f"stage_{s}_s")) * 1e3 for n in ns]
                                  for s in stages},
                   "mean time per stage (ms)", "initial nodes", "Lazy PRM HP20D: time per stage")
    C.save_figure(fig, out / "paper6d_fig11.png")


def _summary(rows: list[dict[str, Any]], ns: tuple[int, ...], runs: int, elapsed: float,
             args: argparse.Namespace, problem: C.BenchProblem) -> dict[str, Any]:
    def block(planner: str) -> dict[str, Any]:
        sel = [r for r in rows if r["planner"] == planner]
        per_n = {}
        for n in ns:
            cell = [r for r in sel if r["initial_nodes"] == n]
            per_n[str(n)] = {
                "success_rate": sum(r["status"] == "SUCCESS" for r in cell) / max(len(cell), 1),
                "median_time_ms": C.median(_sel(rows, planner, n, "time_s")) * 1e3,
                "median_collision_checks": C.median(_sel(rows, planner, n, "collision_checks")),
                "median_path_nodes": C.median(_sel(rows, planner, n, "path_nodes")),
            }
        return {"success_rate": sum(r["status"] == "SUCCESS" for r in sel) / max(len(sel), 1), "per_nodes": per_n}

    out: dict[str, Any] = {
        "bench": "6d",
        "runs": runs,
        "initial_nodes": list(ns),
        "time_limit_s": args.time,
        "elapsed_s": round(elapsed, 3),
        "machine_speed_py_loop_s": C.machine_speed(),  # see ``common.machine_speed``
        "problem": {"start": list(problem.start), "goal": list(problem.goal)},
        "lazyprm": block("lazyprm"),
        "paper": {"time_s": 15.0, "path_nodes": 5, "elbow_initial_nodes": 500},
    }
    if any(r["planner"] == "lazyprm_plain" for r in rows):
        out["baseline"] = block("lazyprm_plain")
        n0 = 500 if 500 in ns else ns[-1]
        out[f"ratio_time_lazyprm_over_plain_at_{n0}"] = C.ratio(
            C.median(_sel(rows, "lazyprm", n0, "time_s")), C.median(_sel(rows, "lazyprm_plain", n0, "time_s")))
    return out


def summary_table(rows: list[dict[str, Any]], ns: tuple[int, ...]) -> str:
    """The document's table: per roadmap size, ours against the plain lazy PRM (same seeds); the paper reports
    15 s at best and 5 path nodes."""
    planners = ["lazyprm"] + (["lazyprm_plain"] if any(r["planner"] == "lazyprm_plain" for r in rows) else [])
    body = []
    for n in ns:
        line: list[Any] = [n]
        for planner in planners:
            sel = [r for r in rows if r["planner"] == planner and r["initial_nodes"] == n]
            t = _sel(rows, planner, n, "time_s")
            line += [f"{len(t)}/{len(sel)}", f"{C.median(t) * 1e3:.3g}" if t else "-",
                     C.median(_sel(rows, planner, n, "path_nodes")),
                     C.median(_sel(rows, planner, n, "collision_checks"))]
        body.append(line)
    headers = ["initial nodes"]
    for planner in planners:
        headers += [f"{planner} success", f"{planner} median (ms)", f"{planner} path nodes", f"{planner} checks"]
    return C.markdown_table(headers, body)


def _markdown(rows: list[dict[str, Any]], ns: tuple[int, ...], summary: dict[str, Any]) -> str:
    stages = C.stage_names(rows)
    headers = ["initial nodes", "success", "median time (ms)", "mean time (ms)", "p95 time (ms)",
               "median path nodes", "median collision calls"] + [f"{s} (ms)" for s in stages]
    text = ""
    for planner in ["lazyprm"] + (["lazyprm_plain"] if "baseline" in summary else []):
        body = []
        for n in ns:
            sel = [r for r in rows if r["planner"] == planner and r["initial_nodes"] == n]
            t = _sel(rows, planner, n, "time_s")
            body.append([n, f"{len(t)}/{len(sel)}", C.median(t) * 1e3, C.mean(t) * 1e3, C.percentile(t, 95) * 1e3,
                         C.median(_sel(rows, planner, n, "path_nodes")),
                         C.median(_sel(rows, planner, n, "collision_checks"))]
                        + [C.mean(_sel(rows, planner, n, f"stage_{s}_s")) * 1e3 for s in stages])
        text += f"\n**{planner}** (HP20D, paper workspace)\n\n" + C.markdown_table(headers, body)
    return text
