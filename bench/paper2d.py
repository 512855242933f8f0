"""``servoplan bench 2d``: the paper's 2-D Lazy PRM experiment (section 3.1.1, Figs. 4-6).

10 runs x max connections k in [5, 10, 15] x initial nodes n in [30, 50, 100, 200, 500] on a paper-sized
map (a 10 x 10 rectangle with eight convex polygons, start and goal in opposite corners, like Fig. 3), for four
configurations of the same Lazy PRM, in the same process on the same seeds:

``paper``
    The paper's setting: segments checked at sampled points at the step f_ss(n) stored per edge
    (``sampled_segments``: the exact segment test of point2d is not used), then the accepted path checked again at
    the minimum step (``min_step = certify_step = 0.01`` map units, the contract's resolution), no shortcut, no
    pull, the candidate's nodes only (``node_neighbourhood = 0``), collision and vertex seeds.
``paper_fixed``
    The ablation of the variable step: ``paper`` with f_ss constant at the minimum step (``variable_step`` off).
``exact``
    Our extension (the planner's defaults): exact segment tests of whole candidates, shortcut, certified exactly.
``plain``
    The plain Bohlin-Kavraki lazy PRM (``lazyprm_plain``: fixed step 0.01, no vertex seeds, no final check).

The bench is a long-lived process: it loads the Lazy PRM's compiled kernels first (``load_kernels``), as a service
would at start-up, so the times are those of a warm process (a one-shot ``servoplan plan`` runs the numpy versions).

Recorded per run: planning time, path nodes as searched (``raw_path_nodes``: the paper's count) and as returned
(after our shortcut), collision-checker calls, time per stage, enhancement rounds.

Outputs under ``--out``: ``paper2d.csv``, ``paper2d_fig4.png`` (time and path nodes), ``paper2d_fig5.png``
(collision calls), ``paper2d_fig6.png`` (time per stage), ``paper2d_map.png``, ``paper2d.md`` (tables).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from servoplan.bench import common as C
from servoplan.bench.report import write_report

HELP = "the paper's 2-D Lazy PRM experiment (Figs. 4-6): k x initial nodes, 10 runs each, paper mode and ours"
EPILOG = """examples:
  servoplan bench 2d                    full grid (10 runs x k [5,10,15] x n [30,50,100,200,500])
  servoplan bench 2d --quick            1 run x k [5,10] x n [30,100]
  servoplan bench 2d --configs paper,paper_fixed --runs 20
"""

NODES = (30, 50, 100, 200, 500)
NEIGHBOURS = (5, 10, 15)
#: the setting the summary calls "paper-sized" (k = 10, n = 100: the paper's elbow)
DEFAULT_K, DEFAULT_N = 10, 100
#: the paper's planner on point2d: sampled segments at f_ss(n), the final check at the minimum step, no shortcut
PAPER_MODE: dict[str, Any] = {
    "sampled_segments": True, "min_step": 0.01, "certify_step": 0.01, "swept_certify": False, "shortcut": False,
    "pull": False, "node_neighbourhood": 0,
}
#: configuration -> (planner, options); ``paper`` first (the summary's subject), the baseline last
CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "paper": ("lazyprm", PAPER_MODE),
    "paper_fixed": ("lazyprm", {**PAPER_MODE, "variable_step": False}),
    "exact": ("lazyprm", {}),
    "plain": ("lazyprm_plain", {}),
}
#: what the figures plot (the ablation ``paper_fixed`` is in the tables)
PLOTTED = ("paper", "exact", "plain")
#: the paper's figures (section 3.1.1 and the conclusions): fastest solution 50 ms with 23 path nodes, elbow n = 100
PAPER = {"min_time_ms": 50.0, "path_nodes": 23, "elbow_initial_nodes": 100}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the 2-D bench."""
    p.add_argument("--runs", type=int, default=None, help="runs per (k, n) cell (default 10; --quick: 1)")
    p.add_argument("--time", type=float, default=5.0, help="time limit per run in seconds (default 5)")
    p.add_argument("--seed", type=int, default=0, help="base seed (run r of a cell uses seed + r)")
    p.add_argument("--configs", default=",".join(CONFIGS),
                   help=f"comma-separated configurations (default all: {', '.join(CONFIGS)})")
    p.add_argument("--simplify", action="store_true",
                   help="let plan() smooth paths the planner did not shorten (default: off, raw paths)")
    p.add_argument("--replot", action="store_true", help="only redraw the PNGs from an existing paper2d.csv")
    p.add_argument("--no-baseline", action="store_true", help="skip the plain lazy PRM baseline")


def _grid(args: argparse.Namespace) -> tuple[tuple[int, ...], tuple[int, ...], int]:
    if args.quick:
        return (5, 10), (30, 100), args.runs or 1
    return NEIGHBOURS, NODES, args.runs or 10


def _configs(args: argparse.Namespace) -> list[str]:
    from servoplan.contract.errors import InvalidRequest

    names = [c.strip() for c in str(args.configs).split(",") if c.strip()]
    for c in names:
        if c not in CONFIGS:
            raise InvalidRequest(f"unknown configuration '{c}' (known: {', '.join(CONFIGS)})", field="configs")
    if args.no_baseline:
        names = [c for c in names if c != "plain"]
    if not names:
        raise InvalidRequest("no configuration to run", field="configs")
    return names


def run(args: argparse.Namespace) -> int:
    """Run the grid, write CSV/PNG/markdown under ``args.out``, print the JSON summary."""
    from servoplan.cli import emit_json

    C.quiet_ompl()
    from servoplan.planners.lazy_prm import load_kernels

    load_kernels()
    out = Path(args.out)
    ks, ns, runs = _grid(args)
    problem = C.paper2d_problem()
    if getattr(args, "replot", False):
        rows0 = C.read_csv(out / "paper2d.csv")
        ks = tuple(sorted({int(r["k"]) for r in rows0}))
        ns = tuple(sorted({int(r["initial_nodes"]) for r in rows0}))
        _plots(rows0, out, ks, ns)
        return 0
    configs = _configs(args)
    rows: list[dict[str, Any]] = []
    example: list[list[float]] | None = None
    k0 = DEFAULT_K if DEFAULT_K in ks else ks[-1]
    n0 = DEFAULT_N if DEFAULT_N in ns else ns[-1]
    t_start = time.perf_counter()
    with C.progress(len(configs) * len(ks) * len(ns) * runs, "bench 2d") as advance:
        # the configurations of one (k, n, run) back to back: load on the machine drifts, and every ratio compares
        # runs made at the same moment
        for k in ks:
            for n in ns:
                for r in range(runs):
                    for config in configs:
                        planner, extra = CONFIGS[config]
                        opts = C.lazy_options(initial_nodes=n, max_nearest_neighbors=k, **extra)
                        data = problem.request(planner, args.time, seed=args.seed + r, options=opts,
                                               simplify=args.simplify)
                        res = C.run_plan(data, label=planner)
                        rows.append(_row(res, config, planner, k, n, r))
                        if example is None and config == configs[0] and res.solved and (k, n) == (k0, n0):
                            example = res.path
                        advance()
    elapsed = time.perf_counter() - t_start
    C.write_csv(out / "paper2d.csv", rows)
    _plots(rows, out, ks, ns)
    _map_plot(problem, example, configs[0], out / "paper2d_map.png")
    summary = _summary(rows, configs, ks, ns, runs, elapsed, args)
    write_report(out, "paper2d", _markdown(rows, configs, ks, ns, summary),
                 summary=summary_table(rows, configs, ks, ns))
    emit_json(summary)
    return 0


def _row(res: C.Run, config: str, planner: str, k: int, n: int, r: int) -> dict[str, Any]:
    row: dict[str, Any] = {
        "config": config, "planner": planner, "k": k, "initial_nodes": n, "run": r, "status": res.status,
        "time_s": res.time_s, "wall_s": res.wall_s, "path_nodes": res.path_nodes,
        "raw_path_nodes": res.extra.get("raw_path_nodes", ""), "collision_checks": res.collision_checks,
        "path_length": res.path_length, "enhancements": res.extra.get("enhancements", 0),
        "candidates": res.extra.get("candidates", 0),
    }
    for stage, t in res.stages_s.items():
        row[f"stage_{stage}_s"] = t
    return row


def _ok(rows: list[dict[str, Any]], config: str, k: int | None = None, n: int | None = None) -> list[dict[str, Any]]:
    return [r for r in rows if r["config"] == config and r["status"] == "SUCCESS"
            and (k is None or int(r["k"]) == k) and (n is None or int(r["initial_nodes"]) == n)]


def _cell(rows: list[dict[str, Any]], config: str, k: int | None, n: int, key: str) -> list[float]:
    return [float(r[key]) for r in _ok(rows, config, k, n) if r.get(key, "") != ""]


def _plots(rows: list[dict[str, Any]], out: Path, ks: tuple[int, ...], ns: tuple[int, ...]) -> None:
    """Figs. 4-6 with one line (Fig. 6: one panel) per configuration (paper mode, exact, plain), all k pooled (the
    tables give each k)."""
    configs = [c for c in PLOTTED if any(r["config"] == c for r in rows)]
    if not configs:
        return
    # Fig. 4: overall time and path nodes as searched vs initial nodes
    fig, ax = C.figure(2, 1, width=5.6)
    C.errorbar_series(ax[0][0], ns, {c: [_cell(rows, c, None, n, "time_s") for n in ns] for c in configs},
                      "planning time (ms)", "initial nodes", "Lazy PRM 2-D: overall time", scale=1e3, logy=True)
    C.errorbar_series(ax[0][1], ns, {c: [_cell(rows, c, None, n, "raw_path_nodes") for n in ns] for c in configs},
                      "path nodes as searched", "initial nodes", "Lazy PRM 2-D: nodes of the solution path")
    C.save_figure(fig, out / "paper2d_fig4.png")
    # Fig. 5: collision-checker calls
    fig, ax = C.figure(1, 1, width=6.0)
    C.errorbar_series(ax[0][0], ns, {c: [_cell(rows, c, None, n, "collision_checks") for n in ns] for c in configs},
                      "collision-checker calls", "initial nodes", "Lazy PRM 2-D: collision calls", logy=True)
    C.save_figure(fig, out / "paper2d_fig5.png")
    # Fig. 6: mean time per stage, stacked, one panel per configuration
    stages = C.stage_names(rows)
    fig, ax = C.figure(len(configs), 1, width=4.2, height=3.6)
    for j, c in enumerate(configs):
        C.stacked_bars(ax[0][j], ns,
                       {s: [C.mean(_cell(rows, c, None, n, f"stage_{s}_s")) * 1e3 for n in ns] for s in stages},
                       "mean time per stage (ms)", "initial nodes", f"{c}: time per stage")
    C.save_figure(fig, out / "paper2d_fig6.png")


def _map_plot(problem: C.BenchProblem, path: list[list[float]] | None, config: str, target: Path) -> None:
    """The map in the form of the paper's Fig. 3: polygons, start (green), goal (magenta), a solution path."""
    from matplotlib.patches import Polygon

    fig, ax = C.figure(1, 1, width=5.0, height=5.0)
    a = ax[0][0]
    for poly in problem.scene.polygons:
        a.add_patch(Polygon(poly, closed=True, facecolor="0.6", edgecolor="0.2"))
    if path:
        p = list(zip(*path, strict=True))
        a.plot(p[0], p[1], "-o", color="tab:blue", markersize=3, label=f"{config} path ({len(path)} nodes)")
    a.plot(*problem.start, "o", color="green", markersize=9, label="q_init")
    a.plot(*problem.goal, "o", color="magenta", markersize=9, label="q_goal")
    bounds = problem.bounds or C.PAPER2D_BOUNDS
    a.set_xlim(*bounds[0])
    a.set_ylim(*bounds[1])
    a.set_aspect("equal")
    a.set_title(f"paper-sized 2-D map (k = {DEFAULT_K}, n = {DEFAULT_N})")
    a.legend(fontsize=7, loc="lower right", framealpha=0.85)
    C.save_figure(fig, target)


def _med(rows: list[dict[str, Any]], config: str, key: str, k: int | None = None, n: int | None = None) -> float:
    return C.median(float(r[key]) for r in _ok(rows, config, k, n) if r.get(key, "") != "")


def _success(rows: list[dict[str, Any]], config: str) -> float:
    sel = [r for r in rows if r["config"] == config]
    return sum(r["status"] == "SUCCESS" for r in sel) / max(len(sel), 1)


def _best_cell(rows: list[dict[str, Any]], config: str, ks: tuple[int, ...],
               ns: tuple[int, ...]) -> tuple[float, int, int] | None:
    """(median time s, k, n) of the cell with the lowest median time, over cells where every run succeeded."""
    cells = []
    for k in ks:
        for n in ns:
            sel = [r for r in rows if r["config"] == config and int(r["k"]) == k and int(r["initial_nodes"]) == n]
            if sel and all(r["status"] == "SUCCESS" for r in sel):
                cells.append((_med(rows, config, "time_s", k, n), k, n))
    return min(cells) if cells else None


def _fastest_run(rows: list[dict[str, Any]], config: str) -> dict[str, Any] | None:
    ok = _ok(rows, config)
    return min(ok, key=lambda r: float(r["time_s"])) if ok else None


def _block(rows: list[dict[str, Any]], config: str, ks: tuple[int, ...], ns: tuple[int, ...]) -> dict[str, Any]:
    best = _best_cell(rows, config, ks, ns)
    fastest = _fastest_run(rows, config)
    k0 = DEFAULT_K if DEFAULT_K in ks else ks[-1]
    n0 = DEFAULT_N if DEFAULT_N in ns else ns[-1]
    return {
        "success_rate": _success(rows, config),
        "median_time_ms": _med(rows, config, "time_s") * 1e3,
        "median_time_ms_default": _med(rows, config, "time_s", k0, n0) * 1e3,
        "best_cell": None if best is None else {"k": best[1], "initial_nodes": best[2],
                                                "median_time_ms": best[0] * 1e3,
                                                "median_raw_path_nodes": _med(rows, config, "raw_path_nodes",
                                                                              best[1], best[2])},
        "fastest_run": None if fastest is None else {
            "time_ms": float(fastest["time_s"]) * 1e3, "k": int(fastest["k"]),
            "initial_nodes": int(fastest["initial_nodes"]), "raw_path_nodes": fastest["raw_path_nodes"],
            "path_nodes": int(fastest["path_nodes"])},
        "median_raw_path_nodes": _med(rows, config, "raw_path_nodes"),
        "median_path_nodes": _med(rows, config, "path_nodes"),
        "median_collision_checks": _med(rows, config, "collision_checks"),
        "enhancement_rate": (sum(int(r["enhancements"] or 0) > 0 for r in rows if r["config"] == config)
                             / max(sum(r["config"] == config for r in rows), 1)),
    }


def _paired_ratio(rows: list[dict[str, Any]], a: str, b: str, key: str) -> float:
    """Median over the (k, n, run) where both configurations solved of ``a``'s value over ``b``'s (same seed, run
    back to back)."""
    other = {(int(r["k"]), int(r["initial_nodes"]), int(r["run"])): float(r[key]) for r in _ok(rows, b)}
    return C.median(float(r[key]) / other[(int(r["k"]), int(r["initial_nodes"]), int(r["run"]))]
                    for r in _ok(rows, a) if other.get((int(r["k"]), int(r["initial_nodes"]), int(r["run"])), 0) > 0)


def _summary(rows: list[dict[str, Any]], configs: list[str], ks: tuple[int, ...], ns: tuple[int, ...], runs: int,
             elapsed: float, args: argparse.Namespace) -> dict[str, Any]:
    k0 = DEFAULT_K if DEFAULT_K in ks else ks[-1]
    n0 = DEFAULT_N if DEFAULT_N in ns else ns[-1]
    out: dict[str, Any] = {
        "bench": "2d",
        "runs_per_cell": runs,
        "grid": {"k": list(ks), "initial_nodes": list(ns)},
        "default_setting": {"k": k0, "initial_nodes": n0},
        "time_limit_s": args.time,
        "elapsed_s": round(elapsed, 3),
        "machine_speed_py_loop_s": C.machine_speed(),  # see ``common.machine_speed``
        "configs": {c: _block(rows, c, ks, ns) for c in configs},
        "paper": dict(PAPER),
    }
    if "paper" in configs and "paper_fixed" in configs:
        # same planner, same seeds: the variable step against f_ss constant at the minimum step
        out["ratio_time_variable_over_fixed"] = C.ratio(_med(rows, "paper", "time_s"),
                                                        _med(rows, "paper_fixed", "time_s"))
        out["ratio_checks_variable_over_fixed"] = C.ratio(_med(rows, "paper", "collision_checks"),
                                                          _med(rows, "paper_fixed", "collision_checks"))
        out["ratio_time_variable_over_fixed_default"] = C.ratio(_med(rows, "paper", "time_s", k0, n0),
                                                                _med(rows, "paper_fixed", "time_s", k0, n0))
        out["ratio_time_variable_over_fixed_paired"] = _paired_ratio(rows, "paper", "paper_fixed", "time_s")
    for c in ("paper", "exact"):
        if c in configs and "plain" in configs:
            out[f"ratio_time_{c}_over_plain"] = C.ratio(_med(rows, c, "time_s"), _med(rows, "plain", "time_s"))
            out[f"ratio_checks_{c}_over_plain"] = C.ratio(_med(rows, c, "collision_checks"),
                                                          _med(rows, "plain", "collision_checks"))
    return out


def summary_table(rows: list[dict[str, Any]], configs: list[str], ks: tuple[int, ...], ns: tuple[int, ...]) -> str:
    """The document's table: the paper's figures beside each configuration's, same runs."""
    def solved(c: str) -> str:
        sel = [r for r in rows if r["config"] == c]
        return f"{sum(r['status'] == 'SUCCESS' for r in sel)}/{len(sel)}"

    def best(c: str) -> str:
        b = _best_cell(rows, c, ks, ns)
        return "-" if b is None else f"{b[0] * 1e3:.3g} (k = {b[1]}, n = {b[2]})"

    def fastest(c: str) -> str:
        f = _fastest_run(rows, c)
        return "-" if f is None else f"{float(f['time_s']) * 1e3:.3g} ({f['raw_path_nodes']} nodes)"

    def med(c: str, key: str, scale: float = 1.0) -> str:
        v = _med(rows, c, key) * scale
        return "-" if v != v else f"{v:.3g}"

    body = [
        ["success", "-"] + [solved(c) for c in configs],
        ["fastest solution, ms (path nodes as searched)", "50 (23 nodes)"] + [fastest(c) for c in configs],
        ["fastest cell, median ms (all runs solved)", "-"] + [best(c) for c in configs],
        ["median over the grid (ms)", "-"] + [med(c, "time_s", 1e3) for c in configs],
        ["median path nodes as searched", "23"] + [med(c, "raw_path_nodes") for c in configs],
        ["median path nodes returned", "-"] + [med(c, "path_nodes") for c in configs],
        ["median collision calls", "-"] + [med(c, "collision_checks") for c in configs],
    ]
    return C.markdown_table(["", "the paper (text, Figs. 4-5)"] + [f"{c} mode" if c == "paper" else c
                                                                   for c in configs], body)


def _markdown(rows: list[dict[str, Any]], configs: list[str], ks: tuple[int, ...], ns: tuple[int, ...],
              summary: dict[str, Any]) -> str:
    stages = C.stage_names(rows)
    text = summary_table(rows, configs, ks, ns) + "\n"
    if "ratio_time_variable_over_fixed" in summary:
        text += (f"\nVariable step against fixed (``paper`` / ``paper_fixed``, same runs): time "
                 f"{summary['ratio_time_variable_over_fixed']:.3g}x, collision calls "
                 f"{summary['ratio_checks_variable_over_fixed']:.3g}x (medians over the grid); median of the "
                 f"paired per-run time ratios {summary['ratio_time_variable_over_fixed_paired']:.3g}x; at k = "
                 f"{summary['default_setting']['k']}, n = {summary['default_setting']['initial_nodes']}: time "
                 f"{summary['ratio_time_variable_over_fixed_default']:.3g}x.\n")
    headers = ["k", "initial nodes", "success", "median time (ms)", "mean time (ms)", "median raw path nodes",
               "median path nodes", "median collision calls", "runs enhanced"] + [f"{s} (ms)" for s in stages]
    for config in configs:
        body = []
        for k in ks:
            for n in ns:
                sel = [r for r in rows if r["config"] == config and int(r["k"]) == k and int(r["initial_nodes"]) == n]
                ok = [r for r in sel if r["status"] == "SUCCESS"]
                body.append([
                    k, n, f"{len(ok)}/{len(sel)}",
                    C.median(float(r["time_s"]) for r in ok) * 1e3, C.mean(float(r["time_s"]) for r in ok) * 1e3,
                    C.median(float(r["raw_path_nodes"]) for r in ok if r["raw_path_nodes"] != ""),
                    C.median(float(r["path_nodes"]) for r in ok),
                    C.median(float(r["collision_checks"]) for r in ok),
                    f"{sum(int(r['enhancements'] or 0) > 0 for r in sel)}/{len(sel)}",
                ] + [C.mean(_cell(rows, config, k, n, f"stage_{s}_s")) * 1e3 for s in stages])
        planner, opts = CONFIGS[config]
        text += (f"\n**{config}** ({planner}{', ' + ', '.join(f'{a} = {b}' for a, b in opts.items()) if opts else ''};"
                 " point2d, paper-sized map)\n\n" + C.markdown_table(headers, body))
    return text
