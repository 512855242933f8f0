"""``servoplan bench 6d``: the paper's HP20D Lazy PRM experiment (section 3.1.2, Figs. 9-11), and narrow passages.

The paper's query
    40 runs x initial nodes n in [200, 300, 400, 500, 700, 1000, 3000] of the paper's query in
    ``paper_workspace()`` (start beside the cube stack, goal = camera 0.4 m above the target box; see
    ``common.paper6d_problem``). Recorded per run: planning time (roadmap construction included), path nodes as
    searched (``raw_path_nodes``, the paper's count) and as returned (after our shortcut and pull),
    collision-checker calls, time per stage, enhancement rounds. Each run is capped by ``--time``. The baseline, in
    the same process on the same seeds, is the plain Bohlin-Kavraki lazy PRM (``lazyprm_plain``).
Narrow passages (where node enhancement matters)
    The families of ``common.narrow_passage_problem`` (``window``: reach through a window in a wall a little wider
    than the forearm; ``slot``: reach through the slot between two cube stacks), ``--problems`` seeded problems
    each, ``--narrow-runs`` runs x the family's roadmap sizes ``NARROW_NODES`` (small on purpose: there the first
    roadmap usually cannot connect the query; the share where it cannot is reported per size) x the enhancement
    variants ``VARIANTS``: ``off`` (no enhancement: the first roadmap only), ``uniform`` (enhancement with
    uniform and island nodes, no seeds), ``collision`` (plus first-collision seeds), ``vertex`` (plus
    obstacle-vertex seeds), ``both`` (the planner's default). A run's seed fixes its first roadmap, so the variants
    of one run differ only from the first enhancement on, and ``off`` fails exactly where the others enhance. Every
    returned path is re-checked with the exact checker at 0.01 rad
    (``path_valid``).

Outputs under ``--out``: ``paper6d.csv``, ``paper6d_fig9.png`` (time and path nodes), ``paper6d_fig10.png``
(collision calls), ``paper6d_fig11.png`` (time per stage), ``paper6d_narrow.csv``, ``paper6d_narrow.png``
(success and time per variant), ``paper6d.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from servoplan.bench import common as C
from servoplan.bench.report import write_report

HELP = "the paper's HP20D Lazy PRM experiment (Figs. 9-11) and narrow-passage families with enhancement ablations"
EPILOG = """examples:
  servoplan bench 6d                    40 runs x n [200..3000]; window, slot: 5 problems x 8 runs x 3 sizes
  servoplan bench 6d --quick            2 runs x n [200, 500]; 1 problem per family x 2 runs x 1 size
  servoplan bench 6d --runs 10 --time 2 --no-baseline
  servoplan bench 6d --families window --problems 10 --no-paper-query
"""

NODES = (200, 300, 400, 500, 700, 1000, 3000)
#: roadmap sizes of the narrow-passage runs per family: small enough that the first roadmap usually leaves the query
#: unsolved (the slot, open at the top, constrains fewer degrees of freedom than the window: it needs smaller ones)
NARROW_NODES: dict[str, tuple[int, ...]] = {"window": (50, 100, 200), "slot": (20, 35, 50)}
#: ``--quick``: one size per family
QUICK_NODES: dict[str, tuple[int, ...]] = {"window": (100,), "slot": (35,)}
#: enhancement variants (``LazyPRMOptions`` overrides), from none to the planner's default
VARIANTS: dict[str, dict[str, Any]] = {
    "off": {"enhance": False},
    "uniform": {"collision_seeds": False, "vertex_seeds": False},
    "collision": {"vertex_seeds": False},
    "vertex": {"collision_seeds": False},
    "both": {},
}
#: the node kinds enhancement adds (``stats.enhancement_nodes``) and the seed kinds (``stats.enhancement_seeds``)
NODE_KINDS = ("endpoint", "uniform", "collision", "vertex")
SEED_KINDS = ("collision", "vertex")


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
    p.add_argument("--families", default=",".join(C.NARROW_FAMILIES),
                   help="narrow-passage families, comma-separated ('' for none; default: window,slot)")
    p.add_argument("--problems", type=int, default=None, help="problems per family (default 5; --quick: 1)")
    p.add_argument("--narrow-runs", type=int, default=None,
                   help="runs per problem, roadmap size and variant (default 8; --quick: 2)")
    p.add_argument("--narrow-nodes", default=None,
                   help="roadmap sizes of the narrow runs, comma-separated, for every family (default: window "
                        "50,100,200, slot 20,35,50; --quick: window 100, slot 35)")
    p.add_argument("--no-paper-query", action="store_true", help="skip the paper's query (narrow families only)")


def run(args: argparse.Namespace) -> int:
    """Run the experiment, write CSV/PNG/markdown under ``args.out``, print the JSON summary."""
    from servoplan.cli import emit_json

    C.quiet_ompl()
    out = Path(args.out)
    ns = (200, 500) if args.quick else NODES
    runs = args.runs or (2 if args.quick else 40)
    if getattr(args, "replot", False):
        if (out / "paper6d.csv").exists():
            rows0 = C.read_csv(out / "paper6d.csv")
            _plots(rows0, out, tuple(sorted({int(r["initial_nodes"]) for r in rows0})))
        if (out / "paper6d_narrow.csv").exists():
            _narrow_plot(C.read_csv(out / "paper6d_narrow.csv"), out)
        return 0
    families = _families(args)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    problem = None
    if not args.no_paper_query:
        problem = C.paper6d_problem(args.problem_seed)
        rows = _paper_query(problem, args, ns, runs)
    t_paper = time.perf_counter() - t0
    narrow = _narrow_runs(args, families)
    elapsed = time.perf_counter() - t0
    if rows:
        C.write_csv(out / "paper6d.csv", rows)
        _plots(rows, out, ns)
    if narrow:
        C.write_csv(out / "paper6d_narrow.csv", narrow)
        _narrow_plot(narrow, out)
    summary = _summary(rows, ns, runs, elapsed, args, problem) if rows else {"bench": "6d", "elapsed_s": elapsed}
    summary["paper_query_elapsed_s"] = round(t_paper, 3)
    if narrow:
        summary["narrow"] = narrow_summary(narrow)
    body = ((summary_table(rows, ns) + "\n" + _markdown(rows, ns, summary)) if rows else "") + (
        "\n" + narrow_markdown(narrow) if narrow else "")
    table = (summary_table(rows, ns) if rows else "") + ("\n\n" + narrow_table(narrow) if narrow else "")
    write_report(out, "paper6d", body, summary=table)
    emit_json(summary)
    return 0


def _families(args: argparse.Namespace) -> list[str]:
    from servoplan.contract.errors import InvalidRequest

    fams = [f.strip() for f in str(args.families).split(",") if f.strip()]
    for f in fams:
        if f not in C.NARROW_FAMILIES:
            raise InvalidRequest(f"unknown family '{f}' (known: {', '.join(C.NARROW_FAMILIES)})", field="families")
    return fams


def _nodes_arg(args: argparse.Namespace, family: str) -> tuple[int, ...]:
    from servoplan.contract.errors import InvalidRequest

    if args.narrow_nodes is None:
        return (QUICK_NODES if args.quick else NARROW_NODES)[family]
    try:
        ns = tuple(int(x) for x in str(args.narrow_nodes).split(",") if x.strip())
    except ValueError:
        raise InvalidRequest("expected comma-separated integers", field="narrow_nodes") from None
    if not ns or min(ns) < 2:
        raise InvalidRequest("expected roadmap sizes >= 2", field="narrow_nodes")
    return ns


def _paper_query(problem: C.BenchProblem, args: argparse.Namespace, ns: tuple[int, ...],
                 runs: int) -> list[dict[str, Any]]:
    planners = ["lazyprm"] + ([] if args.no_baseline else ["lazyprm_plain"])
    rows: list[dict[str, Any]] = []
    with C.progress(len(planners) * len(ns) * runs, "bench 6d (paper query)") as advance:
        for n in ns:
            for r in range(runs):
                for planner in planners:  # back to back: a drifting machine load hits both alike
                    opts = C.lazy_options(initial_nodes=n, max_nearest_neighbors=args.k)
                    res = C.run_plan(problem.request(planner, args.time, seed=args.seed + r, options=opts,
                                                     simplify=args.simplify),
                                     label=planner)
                    row: dict[str, Any] = {
                        "planner": planner, "initial_nodes": n, "run": r, "status": res.status,
                        "time_s": res.time_s, "wall_s": res.wall_s, "path_nodes": res.path_nodes,
                        "raw_path_nodes": res.extra.get("raw_path_nodes", ""),
                        "collision_checks": res.collision_checks, "path_length": res.path_length,
                        "enhancements": res.extra.get("enhancements", 0),
                    }
                    row.update({f"stage_{s}_s": t for s, t in res.stages_s.items()})
                    rows.append(row)
                    advance()
    return rows


def _narrow_runs(args: argparse.Namespace, families: list[str]) -> list[dict[str, Any]]:
    """Every narrow-passage run: family x problem x roadmap size x variant x run, each path re-checked exactly."""
    if not families:
        return []
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.model import load_robot

    n_problems = args.problems or (1 if args.quick else 5)
    runs = args.narrow_runs or (2 if args.quick else 8)
    sizes = {f: _nodes_arg(args, f) for f in families}
    robot = load_robot("hp20d")
    rows: list[dict[str, Any]] = []
    total = sum(len(sizes[f]) for f in families) * n_problems * len(VARIANTS) * runs
    with C.progress(total, "bench 6d (narrow passages)") as advance:
        for family in families:
            for p in range(n_problems):
                problem = C.narrow_passage_problem(family, args.problem_seed + p)
                checker = CollisionChecker(robot, problem.scene)
                for n in sizes[family]:
                    for r in range(runs):
                        for variant, extra in VARIANTS.items():  # back to back (machine load drifts)
                            opts = C.lazy_options(initial_nodes=n, max_nearest_neighbors=args.k, **extra)
                            res = C.run_plan(problem.request("lazyprm", args.time, seed=args.seed + r, options=opts,
                                                             simplify=args.simplify), label="lazyprm")
                            rows.append(_narrow_row(res, family, p, n, variant, r, checker))
                            advance()
    return rows


def _narrow_row(res: C.Run, family: str, problem: int, n: int, variant: str, r: int,
                checker: Any) -> dict[str, Any]:
    import numpy as np

    nodes = dict(res.extra.get("enhancement_nodes") or {})
    seeds = dict(res.extra.get("enhancement_seeds") or {})
    valid: Any = ""
    if res.solved and res.path:
        P = np.asarray(res.path, dtype=float)
        valid = all(checker.check_motion(P[i], P[i + 1], 0.01) for i in range(P.shape[0] - 1))
    row: dict[str, Any] = {
        "family": family, "problem": problem, "initial_nodes": n, "variant": variant, "run": r,
        "status": res.status, "time_s": res.time_s, "wall_s": res.wall_s,
        "raw_path_nodes": res.extra.get("raw_path_nodes", ""), "path_nodes": res.path_nodes,
        "collision_checks": res.collision_checks, "enhancements": int(res.extra.get("enhancements", 0) or 0),
        "nodes_added": sum(int(v) for v in nodes.values()), "path_valid": valid,
    }
    row.update({f"nodes_{k}": int(nodes.get(k, 0)) for k in NODE_KINDS})
    row.update({f"seeds_{k}": int(seeds.get(k, 0)) for k in SEED_KINDS})
    return row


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
                "median_raw_path_nodes": C.median(_sel(rows, planner, n, "raw_path_nodes")),
                "runs_enhanced": sum(int(r.get("enhancements", 0) or 0) > 0 for r in cell),
            }
        return {"success_rate": sum(r["status"] == "SUCCESS" for r in sel) / max(len(sel), 1),
                "median_raw_path_nodes": C.median(_sel(rows, planner, None, "raw_path_nodes")),
                "median_path_nodes": C.median(_sel(rows, planner, None, "path_nodes")),
                "runs_enhanced": sum(int(r.get("enhancements", 0) or 0) > 0 for r in sel), "per_nodes": per_n}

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
                     f"{C.fmt(C.median(_sel(rows, planner, n, 'raw_path_nodes')))} / "
                     f"{C.fmt(C.median(_sel(rows, planner, n, 'path_nodes')))}",
                     C.median(_sel(rows, planner, n, "collision_checks"))]
        body.append(line)
    headers = ["initial nodes"]
    for planner in planners:
        headers += [f"{planner} success", f"{planner} median (ms)", f"{planner} path nodes raw / returned",
                    f"{planner} checks"]
    body.append(["the paper (best)", "-", "15000", "5", "-"] + (["-"] * 4 if len(planners) > 1 else []))
    return C.markdown_table(headers, body)


def _markdown(rows: list[dict[str, Any]], ns: tuple[int, ...], summary: dict[str, Any]) -> str:
    stages = C.stage_names(rows)
    headers = ["initial nodes", "success", "median time (ms)", "mean time (ms)", "p95 time (ms)",
               "median raw path nodes", "median path nodes", "median collision calls",
               "runs enhanced"] + [f"{s} (ms)" for s in stages]
    text = ""
    for planner in ["lazyprm"] + (["lazyprm_plain"] if "baseline" in summary else []):
        body = []
        for n in ns:
            sel = [r for r in rows if r["planner"] == planner and r["initial_nodes"] == n]
            t = _sel(rows, planner, n, "time_s")
            body.append([n, f"{len(t)}/{len(sel)}", C.median(t) * 1e3, C.mean(t) * 1e3, C.percentile(t, 95) * 1e3,
                         C.median(_sel(rows, planner, n, "raw_path_nodes")),
                         C.median(_sel(rows, planner, n, "path_nodes")),
                         C.median(_sel(rows, planner, n, "collision_checks")),
                         f"{sum(int(r.get('enhancements', 0) or 0) > 0 for r in sel)}/{len(sel)}"]
                        + [C.mean(_sel(rows, planner, n, f"stage_{s}_s")) * 1e3 for s in stages])
        text += f"\n**{planner}** (HP20D, paper workspace)\n\n" + C.markdown_table(headers, body)
    return text


# ------------------------------------------------------------------------------------------------ narrow passages


def _narrow_sel(rows: list[dict[str, Any]], family: str | None = None, variant: str | None = None,
                n: int | None = None) -> list[dict[str, Any]]:
    return [r for r in rows if (family is None or r["family"] == family)
            and (variant is None or r["variant"] == variant) and (n is None or int(r["initial_nodes"]) == n)]


def _is_true(v: Any) -> bool:
    return v is True or str(v) == "True"


def _variant_stats(sel: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in sel if r["status"] == "SUCCESS"]
    fired = [r for r in sel if int(r["enhancements"] or 0) > 0]
    out: dict[str, Any] = {
        "runs": len(sel),
        "success_rate": len(ok) / max(len(sel), 1),
        "enhancement_rate": len(fired) / max(len(sel), 1),
        "mean_enhancements": C.mean(float(r["enhancements"] or 0) for r in sel),
        "mean_nodes_added": C.mean(float(r["nodes_added"] or 0) for r in sel),
        "median_time_ms": C.median(float(r["time_s"]) for r in ok) * 1e3,
        "p95_time_ms": C.percentile([float(r["time_s"]) for r in ok], 95) * 1e3,
        "median_collision_checks": C.median(float(r["collision_checks"]) for r in ok),
        "median_raw_path_nodes": C.median(float(r["raw_path_nodes"]) for r in ok if r["raw_path_nodes"] != ""),
        "median_path_nodes": C.median(float(r["path_nodes"]) for r in ok),
        "invalid_paths": sum(not _is_true(r["path_valid"]) for r in ok),
    }
    out["mean_nodes_by_kind"] = {k: C.mean(float(r[f"nodes_{k}"] or 0) for r in sel) for k in NODE_KINDS}
    out["mean_seeds_by_kind"] = {k: C.mean(float(r[f"seeds_{k}"] or 0) for r in sel) for k in SEED_KINDS}
    return out


def narrow_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per family: per variant (all sizes pooled, and per size) success, enhancement rate and size, time, nodes;
    ``first_roadmap_unsolved``: the share of runs whose first roadmap left the query unsolved (``off`` failed), per
    roadmap size; ``ratio_time_<variant>_over_both``: what dropping seed kinds costs (medians over successes)."""
    out: dict[str, Any] = {}
    for family in dict.fromkeys(r["family"] for r in rows):
        sizes = sorted({int(r["initial_nodes"]) for r in _narrow_sel(rows, family)})
        fam: dict[str, Any] = {"problems": len({r["problem"] for r in _narrow_sel(rows, family)}),
                               "initial_nodes": sizes, "variants": {}}
        for v in VARIANTS:
            sel = _narrow_sel(rows, family, v)
            if not sel:
                continue
            block = _variant_stats(sel)
            block["per_nodes"] = {str(n): _variant_stats(_narrow_sel(rows, family, v, n)) for n in sizes}
            fam["variants"][v] = block
        off = _narrow_sel(rows, family, "off")
        if off:
            fam["first_roadmap_unsolved"] = {str(n): sum(r["status"] != "SUCCESS" for r in _narrow_sel(off, n=n))
                                             / max(len(_narrow_sel(off, n=n)), 1) for n in sizes}
        both = fam["variants"].get("both")
        if both:
            for v, block in fam["variants"].items():
                if v not in ("both", "off"):
                    fam[f"ratio_time_{v}_over_both"] = C.ratio(block["median_time_ms"], both["median_time_ms"])
        out[family] = fam
    return out


def narrow_table(rows: list[dict[str, Any]]) -> str:
    """The document's table of the narrow families: per family and variant (roadmap sizes pooled)."""
    headers = ["family", "variant", "success", "runs enhanced", "rounds (mean)", "nodes added (mean)",
               "collision / vertex seeds (mean)", "median time (ms)", "p95 time (ms)", "raw / returned path nodes",
               "invalid paths"]
    body = []
    for family in dict.fromkeys(r["family"] for r in rows):
        for v in VARIANTS:
            sel = _narrow_sel(rows, family, v)
            if not sel:
                continue
            st = _variant_stats(sel)
            seeds = st["mean_seeds_by_kind"]
            ok = sum(r["status"] == "SUCCESS" for r in sel)
            fired = sum(int(r["enhancements"] or 0) > 0 for r in sel)
            body.append([family, v, f"{ok}/{len(sel)}", f"{fired}/{len(sel)}", st["mean_enhancements"],
                         st["mean_nodes_added"],
                         f"{C.fmt(seeds['collision'])} / {C.fmt(seeds['vertex'])}",
                         st["median_time_ms"], st["p95_time_ms"],
                         f"{C.fmt(st['median_raw_path_nodes'])} / {C.fmt(st['median_path_nodes'])}",
                         st["invalid_paths"]])
    return C.markdown_table(headers, body)


def narrow_markdown(rows: list[dict[str, Any]]) -> str:
    """The narrow families in full: the pooled table, then per roadmap size, with the nodes added by kind."""
    text = ("\n**Narrow passages** (HP20D; `off` = no enhancement, `uniform` = enhancement without seeds; "
            "roadmap sizes pooled; times over the solved runs)\n\n" + narrow_table(rows) + "\n")
    headers = ["family", "initial nodes", "variant", "success", "runs enhanced", "endpoint / uniform / collision / "
               "vertex nodes added (mean)", "median time (ms)", "median collision calls"]
    body = []
    for family in dict.fromkeys(r["family"] for r in rows):
        for n in sorted({int(r["initial_nodes"]) for r in _narrow_sel(rows, family)}):
            for v in VARIANTS:
                sel = _narrow_sel(rows, family, v, n)
                if not sel:
                    continue
                st = _variant_stats(sel)
                kinds = " / ".join(C.fmt(st["mean_nodes_by_kind"][k]) for k in NODE_KINDS)
                body.append([family, n, v, f"{sum(r['status'] == 'SUCCESS' for r in sel)}/{len(sel)}",
                             f"{sum(int(r['enhancements'] or 0) > 0 for r in sel)}/{len(sel)}", kinds,
                             st["median_time_ms"], st["median_collision_checks"]])
    return text + "\n**Narrow passages per roadmap size**\n\n" + C.markdown_table(headers, body)


def _narrow_plot(rows: list[dict[str, Any]], out: Path) -> None:
    """``paper6d_narrow.png``: per family, success rate (top) and planning time (bottom) per variant vs roadmap size."""
    import numpy as np

    families = list(dict.fromkeys(r["family"] for r in rows))
    if not families:
        return
    fig, ax = C.figure(len(families), 2, width=5.2, height=3.8)
    for j, family in enumerate(families):
        sizes = sorted({int(r["initial_nodes"]) for r in _narrow_sel(rows, family)})
        variants = [v for v in VARIANTS if _narrow_sel(rows, family, v)]
        pos = np.arange(len(sizes))
        width = 0.8 / max(len(variants), 1)
        for i, v in enumerate(variants):
            rates = [_variant_stats(_narrow_sel(rows, family, v, n))["success_rate"] for n in sizes]
            ax[0][j].bar(pos + (i - (len(variants) - 1) / 2) * width, rates, width=width, label=v)
        ax[0][j].set_xticks(pos, [str(n) for n in sizes])
        ax[0][j].set_xlabel("initial nodes")
        ax[0][j].set_ylabel("success rate")
        ax[0][j].set_ylim(0, 1.05)
        ax[0][j].set_title(f"{family}: success per enhancement variant")
        ax[0][j].legend(fontsize=7)
        ax[0][j].grid(True, axis="y", alpha=0.3)
        timed = [v for v in variants if v != "off"]
        C.errorbar_series(ax[1][j], sizes,
                          {v: [[float(r["time_s"]) for r in _narrow_sel(rows, family, v, n) if r["status"] == "SUCCESS"]
                               for n in sizes] for v in timed},
                          "planning time (ms)", "initial nodes", f"{family}: time of the solved runs", scale=1e3,
                          logy=True)
    C.save_figure(fig, out / "paper6d_narrow.png")
