"""``servoplan bench 2d``: the paper's 2-D Lazy PRM experiment (section 3.1.1, Figs. 4-6).

10 runs x max connections k in [5, 10, 15] x initial nodes n in [30, 50, 100, 200, 500] on a paper-sized
map (a 10 x 10 rectangle with eight convex polygons, start and goal in opposite corners, like Fig. 3).
Recorded per run: planning time, path nodes, collision-checker calls and time per stage. The baseline,
run in the same process on the same grid and seeds, is the plain Bohlin-Kavraki lazy PRM
(``lazyprm_plain``: fixed step, no vertex seeds); the summary reports our/plain ratios.

Outputs under ``--out``: ``paper2d.csv``, ``paper2d_fig4.png`` (time and path nodes), ``paper2d_fig5.png``
(collision calls), ``paper2d_fig6.png`` (time per stage), ``paper2d.md`` (tables).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from servoplan.bench import common as C
from servoplan.bench.report import write_report

HELP = "the paper's 2-D Lazy PRM experiment (Figs. 4-6): k x initial nodes, 10 runs each"
EPILOG = """examples:
  servoplan bench 2d                    full grid (10 runs x k [5,10,15] x n [30,50,100,200,500])
  servoplan bench 2d --quick            2 runs x k [5,10] x n [30,100]
  servoplan bench 2d --runs 20 --time 2
"""

NODES = (30, 50, 100, 200, 500)
NEIGHBOURS = (5, 10, 15)
#: the setting the summary calls "paper-sized" (k = 10, n = 100: the paper's elbow)
DEFAULT_K, DEFAULT_N = 10, 100


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the 2-D bench."""
    p.add_argument("--runs", type=int, default=None, help="runs per (k, n) cell (default 10; --quick: 2)")
    p.add_argument("--time", type=float, default=5.0, help="time limit per run in seconds (default 5)")
    p.add_argument("--seed", type=int, default=0, help="base seed (run r of a cell uses seed + r)")
    p.add_argument("--simplify", action="store_true",
                   help="shortcut the returned paths (default: off, the paper counts the planner's raw path nodes)")
    p.add_argument("--replot", action="store_true", help="only redraw the PNGs from an existing paper2d.csv")
    p.add_argument("--no-baseline", action="store_true", help="skip the plain lazy PRM baseline")


def _grid(args: argparse.Namespace) -> tuple[tuple[int, ...], tuple[int, ...], int]:
    if args.quick:
        return (5, 10), (30, 100), args.runs or 2
    return NEIGHBOURS, NODES, args.runs or 10


def run(args: argparse.Namespace) -> int:
    """Run the grid, write CSV/PNG/markdown under ``args.out``, print the JSON summary."""
    from servoplan.cli import emit_json

    C.quiet_ompl()
    out = Path(args.out)
    ks, ns, runs = _grid(args)
    problem = C.paper2d_problem()
    if getattr(args, "replot", False):
        rows0 = C.read_csv(out / "paper2d.csv")
        ks = tuple(sorted({int(r["k"]) for r in rows0}))
        ns = tuple(sorted({int(r["initial_nodes"]) for r in rows0}))
        _plots(rows0, out, ks, ns)
        return 0
    planners = ["lazyprm"] + ([] if args.no_baseline else ["lazyprm_plain"])
    rows: list[dict[str, Any]] = []
    example: list[list[float]] | None = None
    k0 = DEFAULT_K if DEFAULT_K in ks else ks[-1]
    n0 = DEFAULT_N if DEFAULT_N in ns else ns[-1]
    t_start = time.perf_counter()
    total = len(planners) * len(ks) * len(ns) * runs
    with C.progress(total, "bench 2d") as advance:
        for planner in planners:
            for k in ks:
                for n in ns:
                    for r in range(runs):
                        opts = C.lazy_options(initial_nodes=n, max_nearest_neighbors=k)
                        data = problem.request(planner, args.time, seed=args.seed + r, options=opts,
                                               simplify=args.simplify)
                        res = C.run_plan(data, label=planner)
                        rows.append(_row(res, planner, k, n, r))
                        if example is None and planner == "lazyprm" and res.solved and (k, n) == (k0, n0):
                            example = res.path
                        advance()
    elapsed = time.perf_counter() - t_start
    C.write_csv(out / "paper2d.csv", rows)
    _plots(rows, out, ks, ns)
    _map_plot(problem, example, out / "paper2d_map.png")
    summary = _summary(rows, ks, ns, runs, elapsed, args)
    write_report(out, "paper2d", _markdown(rows, ks, ns, summary), summary=summary_table(rows, ks, ns))
    emit_json(summary)
    return 0


def _row(res: C.Run, planner: str, k: int, n: int, r: int) -> dict[str, Any]:
    row: dict[str, Any] = {
        "planner": planner, "k": k, "initial_nodes": n, "run": r, "status": res.status,
        "time_s": res.time_s, "wall_s": res.wall_s, "path_nodes": res.path_nodes,
        "raw_path_nodes": res.extra.get("raw_path_nodes", ""), "collision_checks": res.collision_checks,
        "path_length": res.path_length,
    }
    for stage, t in res.stages_s.items():
        row[f"stage_{stage}_s"] = t
    return row


def _cell(rows: list[dict[str, Any]], planner: str, k: int | None, n: int, key: str) -> list[float]:
    return [float(r[key]) for r in rows if r["planner"] == planner and (k is None or r["k"] == k)
            and r["initial_nodes"] == n and r["status"] == "SUCCESS" and r.get(key, "") != ""]


def _plots(rows: list[dict[str, Any]], out: Path, ks: tuple[int, ...], ns: tuple[int, ...]) -> None:
    # Fig. 4: overall time and path nodes vs initial nodes, one line per k
    fig, ax = C.figure(2, 1, width=5.6)
    C.errorbar_series(ax[0][0], ns, {f"k = {k}": [_cell(rows, "lazyprm", k, n, "time_s") for n in ns] for k in ks},
                      "planning time (ms)", "initial nodes", "Lazy PRM 2-D: overall time", scale=1e3,
                      logy=True)
    nodes_key = "raw_path_nodes" if any(r.get("raw_path_nodes", "") != "" for r in rows) else "path_nodes"
    C.errorbar_series(ax[0][1], ns, {f"k = {k}": [_cell(rows, "lazyprm", k, n, nodes_key) for n in ns] for k in ks},
                      "path nodes", "initial nodes", "Lazy PRM 2-D: nodes of the solution path")
    C.save_figure(fig, out / "paper2d_fig4.png")
    # Fig. 5: collision-checker calls
    fig, ax = C.figure(1, 1, width=6.0)
    C.errorbar_series(ax[0][0], ns,
                      {f"k = {k}": [_cell(rows, "lazyprm", k, n, "collision_checks") for n in ns] for k in ks},
                      "collision-checker calls", "initial nodes", "Lazy PRM 2-D: collision calls")
    C.save_figure(fig, out / "paper2d_fig5.png")
    # Fig. 6: mean time per stage (all k pooled), stacked
    stages = C.stage_names(rows)
    fig, ax = C.figure(1, 1, width=6.0)
    C.stacked_bars(ax[0][0], ns,
                   {s: [C.mean(_cell(rows, "lazyprm", None, n, f"stage_{s}_s")) * 1e3 for n in ns] for s in stages},
                   "mean time per stage (ms)", "initial nodes", "Lazy PRM 2-D: time per stage")
    C.save_figure(fig, out / "paper2d_fig6.png")


def _map_plot(problem: C.BenchProblem, path: list[list[float]] | None, target: Path) -> None:
    """The map in the form of the paper's Fig. 3: polygons, start (green), goal (magenta), a solution path."""
    from matplotlib.patches import Polygon

    fig, ax = C.figure(1, 1, width=5.0, height=5.0)
    a = ax[0][0]
    for poly in problem.scene.polygons:
        a.add_patch(Polygon(poly, closed=True, facecolor="0.6", edgecolor="0.2"))
    if path:
        p = list(zip(*path, strict=True))
        a.plot(p[0], p[1], "-o", color="tab:blue", markersize=3, label=f"path ({len(path)} nodes)")
    a.plot(*problem.start, "o", color="green", markersize=9, label="q_init")
    a.plot(*problem.goal, "o", color="magenta", markersize=9, label="q_goal")
    bounds = problem.bounds or C.PAPER2D_BOUNDS
    a.set_xlim(*bounds[0])
    a.set_ylim(*bounds[1])
    a.set_aspect("equal")
    a.set_title(f"paper-sized 2-D map (k = {DEFAULT_K}, n = {DEFAULT_N})")
    a.legend(fontsize=7, loc="lower right", framealpha=0.85)
    C.save_figure(fig, target)


def _summary(rows: list[dict[str, Any]], ks: tuple[int, ...], ns: tuple[int, ...], runs: int, elapsed: float,
             args: argparse.Namespace) -> dict[str, Any]:
    def med(planner: str, key: str, k: int | None = None, n: int | None = None) -> float:
        return C.median(float(r[key]) for r in rows if r["planner"] == planner and r["status"] == "SUCCESS"
                        and (k is None or r["k"] == k) and (n is None or r["initial_nodes"] == n))

    def success(planner: str) -> float:
        sel = [r for r in rows if r["planner"] == planner]
        return sum(r["status"] == "SUCCESS" for r in sel) / max(len(sel), 1)

    cells = [(k, n, med("lazyprm", "time_s", k, n)) for k in ks for n in ns]
    best = min(cells, key=lambda c: c[2] if c[2] == c[2] else float("inf"))
    k0 = DEFAULT_K if DEFAULT_K in ks else ks[-1]
    n0 = DEFAULT_N if DEFAULT_N in ns else ns[-1]
    out: dict[str, Any] = {
        "bench": "2d",
        "runs_per_cell": runs,
        "grid": {"k": list(ks), "initial_nodes": list(ns)},
        "time_limit_s": args.time,
        "elapsed_s": round(elapsed, 3),
        "machine_speed_py_loop_s": C.machine_speed(),  # see ``common.machine_speed``
        "lazyprm": {
            "success_rate": success("lazyprm"),
            "median_time_ms": med("lazyprm", "time_s") * 1e3,
            "median_time_ms_default": med("lazyprm", "time_s", k0, n0) * 1e3,
            "default_setting": {"k": k0, "initial_nodes": n0},
            "best_cell": {"k": best[0], "initial_nodes": best[1], "median_time_ms": best[2] * 1e3},
            "min_time_ms": min((float(r["time_s"]) for r in rows if r["planner"] == "lazyprm"
                                and r["status"] == "SUCCESS"), default=float("nan")) * 1e3,
            "median_path_nodes": med("lazyprm", "path_nodes"),
            "median_collision_checks": med("lazyprm", "collision_checks"),
        },
        "paper": {"min_time_ms": 50.0, "path_nodes": 23, "elbow_initial_nodes": 100},
        "target_median_ms": 2.0,
    }
    if any(r["planner"] == "lazyprm_plain" for r in rows):
        out["baseline"] = {
            "planner": "lazyprm_plain",
            "success_rate": success("lazyprm_plain"),
            "median_time_ms": med("lazyprm_plain", "time_s") * 1e3,
            "median_collision_checks": med("lazyprm_plain", "collision_checks"),
        }
        out["ratio_time_lazyprm_over_plain"] = C.ratio(med("lazyprm", "time_s"), med("lazyprm_plain", "time_s"))
        out["ratio_checks_lazyprm_over_plain"] = C.ratio(med("lazyprm", "collision_checks"),
                                                         med("lazyprm_plain", "collision_checks"))
    return out


def summary_table(rows: list[dict[str, Any]], ks: tuple[int, ...], ns: tuple[int, ...]) -> str:
    """The document's table: the paper's figures beside ours and the plain lazy PRM's, same runs."""
    def cells(planner: str) -> list[tuple[float, int, int]]:
        out = []
        for k in ks:
            for n in ns:
                ok = [r for r in rows if r["planner"] == planner and r["k"] == k and r["initial_nodes"] == n
                      and r["status"] == "SUCCESS"]
                if ok:
                    out.append((C.median(float(r["time_s"]) for r in ok) * 1e3, k, n))
        return out

    def stat(planner: str, key: str, scale: float = 1.0) -> str:
        ok = [float(r[key]) * scale for r in rows if r["planner"] == planner and r["status"] == "SUCCESS"]
        return f"{C.median(ok):.3g}" if ok else "-"

    def solved(planner: str) -> str:
        sel = [r for r in rows if r["planner"] == planner]
        return f"{sum(r['status'] == 'SUCCESS' for r in sel)}/{len(sel)}" if sel else "-"

    best = min(cells("lazyprm"), default=None)
    plain = "lazyprm_plain" if any(r["planner"] == "lazyprm_plain" for r in rows) else None
    body = [
        ["success", "-", solved("lazyprm"), solved(plain) if plain else "-"],
        ["fastest cell, median (ms)", "50 (fastest solution)",
         f"{best[0]:.3g} (k = {best[1]}, n = {best[2]})" if best else "-",
         f"{min(cells(plain))[0]:.3g}" if plain and cells(plain) else "-"],
        ["median over the grid (ms)", "-", stat("lazyprm", "time_s", 1e3),
         stat(plain, "time_s", 1e3) if plain else "-"],
        ["median path nodes", "23", stat("lazyprm", "path_nodes"), stat(plain, "path_nodes") if plain else "-"],
        ["median collision calls", "-", stat("lazyprm", "collision_checks"),
         stat(plain, "collision_checks") if plain else "-"],
    ]
    return C.markdown_table(["", "paper", "ours (lazyprm)", "plain lazy PRM"], body)


def _markdown(rows: list[dict[str, Any]], ks: tuple[int, ...], ns: tuple[int, ...], summary: dict[str, Any]) -> str:
    stages = C.stage_names(rows)
    headers = ["k", "initial nodes", "success", "median time (ms)", "mean time (ms)", "median path nodes",
               "median collision calls"] + [f"{s} (ms)" for s in stages]
    planners = ["lazyprm"] + (["lazyprm_plain"] if "baseline" in summary else [])
    text = ""
    for planner in planners:
        body = []
        for k in ks:
            for n in ns:
                sel = [r for r in rows if r["planner"] == planner and r["k"] == k and r["initial_nodes"] == n]
                ok = [r for r in sel if r["status"] == "SUCCESS"]
                body.append([
                    k, n, f"{len(ok)}/{len(sel)}",
                    C.median(r["time_s"] for r in ok) * 1e3, C.mean(r["time_s"] for r in ok) * 1e3,
                    C.median(r["path_nodes"] for r in ok), C.median(r["collision_checks"] for r in ok),
                ] + [C.mean(_cell(rows, planner, k, n, f"stage_{s}_s")) * 1e3 for s in stages])
        text += f"\n**{planner}** (point2d, paper-sized map)\n\n" + C.markdown_table(headers, body)
    return text
