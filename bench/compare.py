"""``servoplan bench compare``: our Lazy PRM against OMPL's planners on seeded HP20D and UR5 problems.

Problem set (generated on the fly, reproducible from ``--seed``; see ``common.arm_problem``): random valid
start/goal pairs whose straight motion collides, among boxes in three families (``easy``, ``narrow``,
``cluttered``), plus, for the HP20D, the paper workspace with random pairs (``paper``).

Configurations, every one through the same ``plan()`` entry point, hence the same collision checker, the
same OMPL ``SpaceInformation`` and motion validator (max-norm 0.01 rad), the same time limit and seed:

- ``lazyprm``: ours, cold (roadmap construction included), its default options (``--nodes`` overrides the
  initial nodes of every Lazy PRM configuration without its own);
- ``lazyprm_warm``: ours on a warm ``RoadmapCache`` (built by a first query to another goal), new goal;
- ``lazyprm_repeat``: the same query once more on that cache;
- ``lazyprm_n500``, ``lazyprm_n500_warm``, ``lazyprm_n500_repeat``: the same with 500 initial nodes and k = 10
  (the HP20D targets' roadmap);
- ``lazyprm-no_<switch>``: ours, cold, with one improvement switched off (``variable_step``: every edge at the
  fixed ``min_step`` at once, then the certification as usual; ``final_min_step_check``, ``swept_certify`` =
  padded-geometry certification, ``collision_seeds``, ``vertex_seeds``, ``shortcut`` = shortening the accepted
  path before its fine check, ``pull`` = moving its interior nodes towards their neighbours' midpoints,
  ``node_neighbourhood`` = checking unchecked neighbours with a candidate's nodes);
  without the final check ``plan()`` certifies the path itself and reports a colliding one as
  ``PLANNING_FAILED``;
- ``lazyprm+<variant>``: ours, cold, with other option values (``pull_gain_0.4``: the pull moves a node only for
  a 40 % gain instead of the default 10 %: fewer checks, longer paths);
- ``lazyprm_plain``: the plain Bohlin-Kavraki lazy PRM (one fixed step at the contract's 0.01, no vertex seeds);
  ``lazyprm_plain_n500_warm``: the same on a warm 500-node roadmap, new goal (the same-process baseline of the
  warm target);
- ``rrtconnect``, ``prm``, ``prmstar``: OMPL's planners (``prmstar`` is anytime: it spends its whole budget).

The bench loads the Lazy PRM's compiled kernels first (``load_kernels``), as a long-lived process would.

Every returned path is re-checked segment by segment with a fresh checker at 0.01 rad (max-norm);
``path_valid`` records the verdict. Time statistics are over all runs (a failure counts with the time it
took, as in Planner Arena). Each configuration but PRM/PRM* runs ``--repeats`` times per problem from the same
state and its row records the median time (``_run_config``). Outputs under ``--out``: ``compare_runs.csv``,
``compare_summary.csv``, ``compare.md``, ``compare_<robot>.png`` (main configurations), ``compare_ablations.png``,
and one OMPL benchmark log per robot and family (``compare_<robot>_<family>.log``) for
``ompl_benchmark_statistics`` / Planner Arena.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.bench import common as C
from servoplan.bench.report import write_report

HELP = "Lazy PRM (cold, warm, ablations) vs OMPL RRTConnect/PRM/PRMstar and plain lazy PRM on HP20D/UR5 problems"
EPILOG = """examples:
  servoplan bench compare                       20 problems per family (HP20D: 4 families, UR5: 3), 5 s limit
  servoplan bench compare --quick               one easy problem per robot, 1 s limit
  servoplan bench compare --robots ur5 --per-family 5 --planners lazyprm,rrtconnect
"""

#: improvement switches of ``LazyPRMOptions`` measured one at a time (``ABLATIONS``: the option value that turns
#: each off)
SWITCHES = ("variable_step", "final_min_step_check", "swept_certify", "collision_seeds", "vertex_seeds", "shortcut",
            "pull", "node_neighbourhood", "direct", "compiled_lane")
ABLATIONS: dict[str, Any] = {**{s: False for s in SWITCHES}, "node_neighbourhood": 0}
#: other option values measured against the defaults: label suffix -> options
VARIANTS: dict[str, dict[str, Any]] = {"pull_gain_0.4": {"pull_min_gain": 0.4}}
#: label -> (registry planner name, options, mode) ; mode: cold | warm | repeat
#: the roadmap of the HP20D targets ("500 initial nodes"), with k = 10 (the defaults are 100 / 10)
N500 = {"initial_nodes": 500, "max_nearest_neighbors": 10}
CONFIGS: dict[str, tuple[str, dict[str, Any], str]] = {
    "lazyprm": ("lazyprm", {}, "cold"),
    "lazyprm_warm": ("lazyprm", {}, "warm"),
    "lazyprm_repeat": ("lazyprm", {}, "repeat"),
    "lazyprm_n500": ("lazyprm", N500, "cold"),
    "lazyprm_n500_warm": ("lazyprm", N500, "warm"),
    "lazyprm_n500_repeat": ("lazyprm", N500, "repeat"),
    **{f"lazyprm-no_{s}": ("lazyprm", {s: ABLATIONS[s]}, "cold") for s in SWITCHES},
    **{f"lazyprm+{name}": ("lazyprm", opts, "cold") for name, opts in VARIANTS.items()},
    "lazyprm_plain": ("lazyprm_plain", {}, "cold"),
    "lazyprm_plain_n500_warm": ("lazyprm_plain", N500, "warm"),
    "rrtconnect": ("rrtconnect", {}, "cold"),
    "prm": ("prm", {}, "cold"),
    "prmstar": ("prmstar", {}, "cold"),
}
FAMILIES = {"hp20d": ("easy", "narrow", "cluttered", "paper"), "ur5": ("easy", "narrow", "cluttered")}
#: configurations run in a second pass over the problems (see ``run``)
LAST_PASS = ("prm", "prmstar")
#: resolution (rad, max-norm) at which every returned path is re-checked
VERIFY_STEP = 0.01
#: the free direct motion query (``free_direct_goal``): a goal this far from the start (max-norm, rad) at most,
#: reached by a straight motion free at ``FREE_STEP`` (the Lazy PRM's default ``certify_step``)
FREE_SPREAD, FREE_STEP = 0.4, 0.002
#: the planners timed on the free direct motion (planner time, cold, through ``plan()``)
FREE_PLANNERS = ("lazyprm", "rrtconnect")
#: the issue's target for a free direct motion answered by the Lazy PRM (planner time, ms)
FREE_TARGET_MS = 0.3


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the comparison bench."""
    p.add_argument("--per-family", type=int, default=None, help="problems per family and robot (default 20)")
    p.add_argument("--time", type=float, default=None, help="time limit per run, s (default 5; --quick: 1)")
    p.add_argument("--seed", type=int, default=0, help="problem-set seed")
    p.add_argument("--robots", default="hp20d,ur5", help="comma-separated robots (default hp20d,ur5)")
    p.add_argument("--planners", default=",".join(CONFIGS), help="comma-separated configurations")
    p.add_argument("--replot", action="store_true", help="only redraw the plots from an existing compare_runs.csv")
    p.add_argument("--nodes", type=int, default=None,
                   help="initial nodes of the Lazy PRM configurations without their own (default: the planner's)")
    p.add_argument("--repeats", type=int, default=None,
                   help="runs per problem of each configuration but PRM/PRM* (identical seeded work; the median time "
                        "is recorded), default 3; --quick: 1")


def _configs(args: argparse.Namespace) -> dict[str, tuple[str, dict[str, Any], str]]:
    from servoplan.contract.errors import InvalidRequest

    names = [s.strip() for s in args.planners.split(",") if s.strip()]
    bad = [n for n in names if n not in CONFIGS]
    if bad:
        raise InvalidRequest(f"unknown configuration '{bad[0]}' (known: {', '.join(CONFIGS)})", field="planners")
    return {n: CONFIGS[n] for n in names}


def problem_set(robots: list[str], per_family: int, seed: int, quick: bool = False) -> list[C.BenchProblem]:
    """The comparison's problems (``quick``: one ``easy`` problem per robot)."""
    problems: list[C.BenchProblem] = []
    for robot in robots:
        fams = ("easy",) if quick else FAMILIES.get(robot, C.FAMILIES)
        problems += C.arm_problem_set(robot, 1 if quick else per_family, seed=seed, families=fams)
    return problems


def _verify(checker: Any, path: list[list[float]] | None) -> bool:
    if not path:
        return False
    q = np.asarray(path, dtype=float)
    if not checker.is_valid(q[0]):
        return False
    return all(checker.check_motion(q[i], q[i + 1], VERIFY_STEP) for i in range(len(q) - 1))


def run(args: argparse.Namespace) -> int:
    """Run every configuration on every problem, write the outputs, print the JSON summary."""
    from servoplan.cli import emit_json
    from servoplan.contract.errors import InvalidRequest
    from servoplan.robot.checking.factory import default_checker
    from servoplan.robot.model import load_robot

    C.quiet_ompl()
    from servoplan.planners.lazy_prm import load_kernels

    load_kernels()
    out = Path(args.out)
    configs = _configs(args)
    robots = [r.strip() for r in args.robots.split(",") if r.strip()]
    for r in robots:
        if r not in FAMILIES:
            raise InvalidRequest(f"unknown robot '{r}' (known: {', '.join(FAMILIES)})", field="robots")
    if getattr(args, "replot", False):
        rows0 = C.read_csv(out / "compare_runs.csv")
        present = [c for c in configs if any(r["config"] == c for r in rows0)]
        _plot(rows0, [r for r in robots if any(x["robot"] == r for x in rows0)], present, out)
        return 0
    time_limit = args.time if args.time is not None else (1.0 if args.quick else 5.0)
    per_family = args.per_family or 20
    t_gen = time.perf_counter()
    problems = problem_set(robots, per_family, args.seed, quick=args.quick)
    gen_s = time.perf_counter() - t_gen
    runs: dict[str, list[C.Run]] = {name: [] for name in configs}
    rows: list[dict[str, Any]] = []
    speed = [C.machine_speed()]
    t0 = time.perf_counter()
    # OMPL's roadmap planners run in a second pass over the problems, after every other configuration (in one
    # small test a PRM* run slowed the RRTConnect runs after it in the same process ~1.6x)
    passes = [labels for labels in ([c for c in configs if c not in LAST_PASS], [c for c in configs if c in LAST_PASS])
              if labels]
    repeats = max(1, args.repeats if args.repeats is not None else (1 if args.quick else 3))
    free_rows: list[dict[str, Any]] = []
    with C.progress(len(problems) * (len(configs) + 1), "bench compare") as advance:
        for labels in passes:
            for pi, prob in enumerate(problems):
                checker = default_checker(load_robot(prob.robot), prob.scene)
                seed = args.seed * 1_000_003 + pi
                for label in labels:
                    planner, extra, mode = configs[label]
                    opts = C.lazy_options(**{"initial_nodes": args.nodes, **extra}) if planner.startswith("lazyprm") \
                        else None
                    n_runs = 1 if label in LAST_PASS else repeats
                    res = _run_config(prob, planner, opts, mode, label, time_limit, seed, n_runs)
                    res.extra["path_valid"] = _verify(checker, res.path) if res.solved else False
                    res.extra["problem"] = pi
                    runs[label].append(res)
                    rows.append({
                        "problem": prob.name, "robot": prob.robot, "family": prob.family, "config": label,
                        "planner": planner, "status": res.status, "time_s": res.time_s, "wall_s": res.wall_s,
                        "collision_checks": res.collision_checks, "path_nodes": res.path_nodes,
                        "path_length": res.path_length, "path_valid": res.extra["path_valid"],
                        "candidates": res.extra.get("candidates", ""),
                        "repeats": len(res.extra["repeat_times_s"]),
                        "repeat_times_s": " ".join(f"{t:.6g}" for t in res.extra["repeat_times_s"]),
                        "repeats_same_checks": len(res.extra["repeat_checks"]) == 1,
                        **{f"stage_{k}_s": v for k, v in res.stages_s.items()},
                    })
                    advance()
        for pi, prob in enumerate(problems):  # the free direct motion of each problem's start
            checker = default_checker(load_robot(prob.robot), prob.scene)
            free_rows += free_direct(prob, checker, args.seed * 1_000_003 + pi, time_limit, repeats)
            advance()
    elapsed = time.perf_counter() - t0
    speed.append(C.machine_speed())
    args.machine_speed = speed
    C.write_csv(out / "compare_runs.csv", rows)
    summary_rows = _summary_rows(rows, robots, list(configs))
    C.write_csv(out / "compare_summary.csv", summary_rows)
    _write_logs(out, problems, runs, configs, time_limit, args, elapsed)
    _plot(rows, robots, list(configs), out)
    summary = _summary(rows, summary_rows, robots, time_limit, len(problems), elapsed, gen_s, args)
    C.write_csv(out / "compare_free_direct.csv", free_rows)
    summary["free_direct"] = free_direct_summary(free_rows, robots)
    write_report(out, "compare", _markdown(summary_rows, summary) + free_direct_markdown(summary["free_direct"]),
                 summary=summary_table(summary_rows))
    emit_json(summary)
    return 0


def _run_config(prob: C.BenchProblem, planner: str, opts: dict[str, Any] | None, mode: str, label: str,
                time_limit: float, seed: int, n_runs: int) -> C.Run:
    """One configuration on one problem, ``n_runs`` times (each from the same state: a cold run from nothing, a
    warm run on a freshly warmed roadmap, a repeat on a roadmap that has answered the query once); the first run
    is returned with the median of the runs' times (the seeded runs do the same work, see ``repeat_checks``)."""
    from servoplan.planners.api import RoadmapCache

    request = prob.request(planner, time_limit, seed, options=opts)
    runs: list[C.Run] = []
    cache = None
    for _ in range(n_runs):
        if mode == "cold":
            runs.append(C.run_plan(request, label=label))
            continue
        if mode == "warm" or cache is None:  # warm the cache with a query to another goal (not recorded)
            cache = RoadmapCache()
            C.run_plan(prob.request(planner, time_limit, seed, goal=prob.alt_goal, options=opts), cache=cache,
                       label="warmup")
            if mode == "repeat":
                C.run_plan(request, cache=cache, label="warm")
        runs.append(C.run_plan(request, cache=cache, label=label))
    first = runs[0]
    first.extra["repeat_times_s"] = [r.time_s for r in runs]
    first.extra["repeat_checks"] = sorted({r.collision_checks for r in runs})
    first.time_s = C.median(r.time_s for r in runs)
    first.wall_s = C.median(r.wall_s for r in runs)
    return first


def free_direct_goal(checker: Any, start: np.ndarray, rng: np.random.Generator,
                     attempts: int = 200) -> np.ndarray | None:
    """A valid goal within ``FREE_SPREAD`` (max-norm) of ``start`` whose straight motion from it is free at
    ``FREE_STEP``, or ``None`` after ``attempts`` draws."""
    lo, hi = np.asarray(checker.lower, dtype=float), np.asarray(checker.upper, dtype=float)
    for _ in range(attempts):
        goal = np.clip(start + rng.uniform(-FREE_SPREAD, FREE_SPREAD, start.size), lo, hi)
        if checker.is_valid(goal) and checker.check_motion(start, goal, FREE_STEP):
            return goal
    return None


def free_direct(prob: C.BenchProblem, checker: Any, seed: int, time_limit: float,
                repeats: int) -> list[dict[str, Any]]:
    """The free direct motion from the problem's start (``free_direct_goal``): each of ``FREE_PLANNERS`` cold
    through ``plan()``, ``repeats`` times; one row per planner with the median ``plan()`` time (``time_s``: planner
    set-up and result included) and planner time (``planner_s``: the sum of the planner's stages, the Lazy PRM's
    direct-motion stage or OMPL's ``solve``)."""
    start = np.asarray(prob.start, dtype=float)
    goal = free_direct_goal(checker, start, np.random.default_rng([seed, 17]))
    if goal is None:
        return []
    out = []
    for planner in FREE_PLANNERS:
        request = prob.request(planner, time_limit, seed)
        request["goal"] = [float(x) for x in goal]
        runs = [C.run_plan(request, label=planner) for _ in range(repeats)]
        first = runs[0]
        out.append({"problem": prob.name, "robot": prob.robot, "planner": planner, "status": first.status,
                    "time_s": C.median(r.time_s for r in runs), "wall_s": C.median(r.wall_s for r in runs),
                    "planner_s": C.median(sum(r.stages_s.values()) for r in runs),
                    "collision_checks": first.collision_checks, "path_nodes": first.path_nodes,
                    "direct": bool(first.extra.get("direct", False)),
                    "path_valid": _verify(checker, first.path) if first.solved else False})
    return out


def free_direct_summary(rows: list[dict[str, Any]], robots: list[str]) -> dict[str, Any]:
    """Per robot and planner: runs, solved, answered by the direct motion, median ``plan()`` and planner times and
    checks; the Lazy PRM's planner time over RRTConnect's (median of the per-problem ratios) and the target."""
    out: dict[str, Any] = {"target_ms": FREE_TARGET_MS, "spread_rad": FREE_SPREAD, "free_at_rad": FREE_STEP}
    for robot in robots:
        block: dict[str, Any] = {}
        for planner in FREE_PLANNERS:
            sel = [r for r in rows if r["robot"] == robot and r["planner"] == planner]
            block[planner] = {"runs": len(sel), "solved": sum(r["status"] == "SUCCESS" for r in sel),
                              "direct": sum(bool(r["direct"]) for r in sel),
                              "invalid_paths": sum(r["status"] == "SUCCESS" and not r["path_valid"] for r in sel),
                              "median_time_ms": 1e3 * C.median(r["time_s"] for r in sel) if sel else math.nan,
                              "median_planner_ms": 1e3 * C.median(r["planner_s"] for r in sel) if sel else math.nan,
                              "median_checks": C.median(r["collision_checks"] for r in sel) if sel else math.nan}
        by = {(r["problem"], r["planner"]): r for r in rows if r["robot"] == robot}
        ratios = [C.ratio(by[(p, "lazyprm")]["planner_s"], by[(p, "rrtconnect")]["planner_s"])
                  for p, planner in by if planner == "lazyprm" and (p, "rrtconnect") in by]
        block["lazyprm_over_rrtconnect_per_problem_median"] = C.median(ratios) if ratios else math.nan
        out[robot] = block
    return out


def free_direct_markdown(summary: dict[str, Any]) -> str:
    """The free direct motion table of ``compare.md``."""
    body = []
    for robot, block in summary.items():
        if not isinstance(block, dict):
            continue
        for planner in FREE_PLANNERS:
            b = block[planner]
            body.append([robot, planner, b["runs"], b["solved"], b["direct"], b["median_planner_ms"],
                         b["median_time_ms"], b["median_checks"], b["invalid_paths"],
                         block["lazyprm_over_rrtconnect_per_problem_median"] if planner == "lazyprm" else 1.0])
    return (f"\nFree direct motion: from each problem's start to a goal within {summary['spread_rad']} rad (max-norm) "
            f"whose straight motion is free at {summary['free_at_rad']} rad, cold; planner time = the planner's "
            f"stages (the Lazy PRM's direct motion, OMPL's solve), `plan()` time = the whole call's `time_s` "
            f"(target for the Lazy PRM's planner time: <= {summary['target_ms']} ms):\n\n"
            + C.markdown_table(["robot", "planner", "runs", "solved", "direct motion", "median planner time (ms)",
                                "median plan() time (ms)", "median checks", "invalid paths",
                                "planner time / RRTConnect (per-problem median)"], body))


def _stats(sel: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in sel if r["status"] == "SUCCESS"]
    t = [float(r["time_s"]) for r in sel]
    cand = [float(r["candidates"]) for r in sel if r.get("candidates") not in ("", None)]
    return {
        "runs": len(sel),
        "success_rate": len(ok) / max(len(sel), 1),
        "invalid_paths": sum(1 for r in ok if not r["path_valid"]),
        "median_time_ms": C.median(t) * 1e3,
        "p95_time_ms": C.percentile(t, 95) * 1e3,
        "median_time_solved_ms": C.median(float(r["time_s"]) for r in ok) * 1e3,
        "median_checks": C.median(float(r["collision_checks"]) for r in sel),
        "mean_checks": C.mean(float(r["collision_checks"]) for r in sel),
        "median_path_length": C.median(float(r["path_length"]) for r in ok),
        "median_path_nodes": C.median(float(r["path_nodes"]) for r in ok),
        "median_candidates": C.median(cand) if cand else math.nan,  # Lazy PRM: candidate paths checked
    }


def _summary_rows(rows: list[dict[str, Any]], robots: list[str], configs: list[str]) -> list[dict[str, Any]]:
    out = []
    for robot in robots:
        fams = ["all"] + sorted({r["family"] for r in rows if r["robot"] == robot})
        for fam in fams:
            for cfg in configs:
                sel = [r for r in rows if r["robot"] == robot and r["config"] == cfg
                       and (fam == "all" or r["family"] == fam)]
                if sel:
                    out.append({"robot": robot, "family": fam, "config": cfg, **_stats(sel)})
    return out


def _find(summary_rows: list[dict[str, Any]], robot: str, cfg: str, family: str = "all") -> dict[str, Any]:
    for r in summary_rows:
        if r["robot"] == robot and r["config"] == cfg and r["family"] == family:
            return r
    return {}


def _paired_median(rows: list[dict[str, Any]], robot: str, a: str, b: str) -> float:
    """Median over the problems of ``time(a) / time(b)`` (``nan`` if the two share no problem)."""
    tb = {r["problem"]: float(r["time_s"]) for r in rows if r["robot"] == robot and r["config"] == b}
    q = [float(r["time_s"]) / tb[r["problem"]] for r in rows
         if r["robot"] == robot and r["config"] == a and tb.get(r["problem"], 0.0) > 0]
    return C.median(q) if q else math.nan


def _summary(rows: list[dict[str, Any]], summary_rows: list[dict[str, Any]], robots: list[str], time_limit: float,
             n_problems: int, elapsed: float, gen_s: float, args: argparse.Namespace) -> dict[str, Any]:
    def get(robot: str, cfg: str, key: str, family: str = "all") -> float:
        return float(_find(summary_rows, robot, cfg, family).get(key, math.nan))

    out: dict[str, Any] = {
        "bench": "compare",
        "problems": n_problems,
        "time_limit_s": time_limit,
        "initial_nodes": args.nodes,
        "repeats": max((int(r["repeats"]) for r in rows), default=None),
        "repeats_with_different_checks": sum(1 for r in rows if str(r.get("repeats_same_checks")) == "False"),
        "verify_step_rad": VERIFY_STEP,
        "elapsed_s": round(elapsed, 2),
        "generation_s": round(gen_s, 2),
        "machine_speed_py_loop_s": getattr(args, "machine_speed", None),  # before and after (``machine_speed``)
        "per_robot": {},
    }
    for robot in robots:
        cfgs = sorted({r["config"] for r in rows if r["robot"] == robot})
        block: dict[str, Any] = {
            cfg: {k: v for k, v in _find(summary_rows, robot, cfg).items() if k not in ("robot", "family", "config")}
            for cfg in cfgs
        }
        block["ratios"] = {
            "lazyprm_over_rrtconnect_median_time": C.ratio(get(robot, "lazyprm", "median_time_ms"),
                                                           get(robot, "rrtconnect", "median_time_ms")),
            # the median of the per-problem ratios: a gap in one planner's times around its median moves the ratio
            # of the medians by up to ~20 % between runs (UR5), this one hardly
            "lazyprm_over_rrtconnect_per_problem_median": _paired_median(rows, robot, "lazyprm", "rrtconnect"),
            "lazyprm_n500_over_rrtconnect_median_time": C.ratio(get(robot, "lazyprm_n500", "median_time_ms"),
                                                                get(robot, "rrtconnect", "median_time_ms")),
            "lazyprm_over_prm_checks": C.ratio(get(robot, "lazyprm", "median_checks"),
                                               get(robot, "prm", "median_checks")),
            "lazyprm_over_prm_mean_checks": C.ratio(get(robot, "lazyprm", "mean_checks"),
                                                    get(robot, "prm", "mean_checks")),
            "lazyprm_over_plain_median_time": C.ratio(get(robot, "lazyprm", "median_time_ms"),
                                                      get(robot, "lazyprm_plain", "median_time_ms")),
            "lazyprm_over_plain_median_checks": C.ratio(get(robot, "lazyprm", "median_checks"),
                                                        get(robot, "lazyprm_plain", "median_checks")),
            "success_lazyprm_minus_rrtconnect": get(robot, "lazyprm", "success_rate")
            - get(robot, "rrtconnect", "success_rate"),
            **{f"no_{s}_over_lazyprm_median_time": C.ratio(get(robot, f"lazyprm-no_{s}", "median_time_ms"),
                                                           get(robot, "lazyprm", "median_time_ms"))
               for s in SWITCHES},
            **{f"{name}_over_lazyprm_median_time": C.ratio(get(robot, f"lazyprm+{name}", "median_time_ms"),
                                                           get(robot, "lazyprm", "median_time_ms"))
               for name in VARIANTS},
            **{f"{name}_over_lazyprm_median_length": C.ratio(get(robot, f"lazyprm+{name}", "median_path_length"),
                                                             get(robot, "lazyprm", "median_path_length"))
               for name in VARIANTS},
        }
        out["per_robot"][robot] = block
    if "hp20d" in robots:
        out["targets_hp20d"] = {
            "roadmap": N500,
            "cold_median_ms": {"target": 15.0, "measured": get("hp20d", "lazyprm_n500", "median_time_ms")},
            "warm_new_goal_median_ms": {"target": 5.0,
                                        "measured": get("hp20d", "lazyprm_n500_warm", "median_time_ms")},
            "warm_new_goal_over_plain": C.ratio(get("hp20d", "lazyprm_n500_warm", "median_time_ms"),
                                                get("hp20d", "lazyprm_plain_n500_warm", "median_time_ms")),
            "repeated_query_median_ms": {"target": 0.5,
                                         "measured": get("hp20d", "lazyprm_n500_repeat", "median_time_ms")},
            "success_rate": {"target": 0.99, "measured": get("hp20d", "lazyprm_n500", "success_rate")},
            "paper_family_cold_median_ms": get("hp20d", "lazyprm_n500", "median_time_ms", "paper"),
            "default_options": {"cold_median_ms": get("hp20d", "lazyprm", "median_time_ms"),
                                "warm_new_goal_median_ms": get("hp20d", "lazyprm_warm", "median_time_ms"),
                                "repeated_query_median_ms": get("hp20d", "lazyprm_repeat", "median_time_ms")},
        }
    return out


#: the configurations the document's summary shows (the full report has every one)
SUMMARY_CONFIGS = ("lazyprm", "lazyprm_warm", "lazyprm_repeat", "lazyprm_plain", "rrtconnect", "prm")


def summary_table(summary_rows: list[dict[str, Any]]) -> str:
    """The document's table: per robot, the main configurations over all families (``lazyprm_repeat`` is a repeated
    query answered from the roadmap cache)."""
    body = [[r["robot"], _LABELS.get(r["config"], r["config"]), r["runs"], f"{100 * float(r['success_rate']):.0f} %",
             f"{float(r['median_time_ms']):.3g}", f"{float(r['median_checks']):.0f}",
             f"{float(r['median_path_length']):.3g}", r["invalid_paths"]]
            for r in summary_rows if r["family"] == "all" and r["config"] in SUMMARY_CONFIGS]
    return C.markdown_table(["robot", "configuration", "runs", "success", "median time (ms)", "median checks",
                             "median length (rad)", "invalid paths"], body)


def _markdown(summary_rows: list[dict[str, Any]], summary: dict[str, Any]) -> str:
    headers = ["robot", "family", "configuration", "runs", "success", "median time (ms)", "p95 time (ms)",
               "median checks", "median length (rad)", "invalid paths"]
    body = [[r["robot"], r["family"], r["config"], r["runs"], f"{100 * r['success_rate']:.0f} %",
             r["median_time_ms"], r["p95_time_ms"], r["median_checks"], r["median_path_length"], r["invalid_paths"]]
            for r in summary_rows if r["family"] == "all"]
    nodes = f"{summary['initial_nodes']} initial nodes" if summary["initial_nodes"] else \
        "its defaults (100 initial nodes, k = 10)"
    reps = summary.get("repeats") or 1
    text = (f"# `servoplan bench compare`\n\n{summary['problems']} problems, {summary['time_limit_s']} s per run, "
            f"Lazy PRM with {nodes}, `lazyprm_n500*` with 500, k = 10; every configuration but PRM/PRM* run {reps}x "
            f"per problem (median time); paths re-checked at {VERIFY_STEP} rad.\n\n")
    text += C.markdown_table(headers, body)
    fam = [[r["robot"], r["family"], r["config"], r["runs"], f"{100 * r['success_rate']:.0f} %",
            r["median_time_ms"], r["p95_time_ms"], r["median_checks"], r["median_path_length"], r["invalid_paths"]]
           for r in summary_rows if r["family"] != "all"]
    if fam:
        text += "\nPer family:\n\n" + C.markdown_table(headers, fam)
    ratio_rows = []
    for robot, block in summary["per_robot"].items():
        for k, v in block["ratios"].items():
            ratio_rows.append([robot, k, v])
    text += "\nRatios:\n\n" + C.markdown_table(["robot", "ratio", "value"], ratio_rows)
    return text


def _write_logs(out: Path, problems: list[C.BenchProblem], runs: dict[str, list[C.Run]],
                configs: dict[str, tuple[str, dict[str, Any], str]], time_limit: float, args: argparse.Namespace,
                elapsed: float) -> None:
    groups: dict[tuple[str, str], list[int]] = {}
    for i, p in enumerate(problems):
        groups.setdefault((p.robot, p.family), []).append(i)
    for (robot, family), idx in groups.items():
        planners = []
        for label, (planner, extra, mode) in configs.items():
            sel = [r for r in runs[label] if r.extra.get("problem") in idx]
            nodes = extra.get("initial_nodes", args.nodes or "default") if planner.startswith("lazyprm") else "-"
            common = {"planner": planner, "mode": mode, "initial_nodes": nodes,
                      **{k: str(v) for k, v in extra.items() if k != "initial_nodes"}}
            planners.append(C.PlannerRuns(name=f"servoplan_{label}", runs=sel, common=common,
                                          extra_properties={"problem": "INTEGER"}))
        setup = (f"servoplan bench compare: robot {robot}, family {family}, {len(idx)} problems "
                 f"(run i of every planner = problem i), seed {args.seed}.\n"
                 "All planners through servoplan.planners.api.plan: same collision checker, same "
                 "SpaceInformation and motion validator (max-norm 0.01 rad), same time limit.")
        C.write_ompl_log(out / f"compare_{robot}_{family}.log", f"servoplan_compare_{robot}_{family}", planners,
                         time_limit=time_limit, seed=args.seed, setup=setup, total_time=elapsed,
                         properties={"robot": ("VARCHAR(32)", robot), "family": ("VARCHAR(32)", family)})


#: how a configuration is labelled in the plots (a repeated query is answered from the roadmap cache)
_LABELS = {"lazyprm_repeat": "lazyprm_repeat (cached)", "lazyprm_n500_repeat": "lazyprm_n500_repeat (cached)"}


def _is_ablation(config: str) -> bool:
    return config.startswith("lazyprm-") or config.startswith("lazyprm+")


def _plot(rows: list[dict[str, Any]], robots: list[str], configs: list[str], out: Path) -> list[Path]:
    """One figure per robot with the main configurations (``compare_<robot>.png``) and one with the ablations
    beside the default Lazy PRM (``compare_ablations.png``); returns the files written."""
    main = [c for c in configs if not _is_ablation(c)]
    ablations = ["lazyprm", *[c for c in configs if _is_ablation(c)]] if any(map(_is_ablation, configs)) else []
    written = []
    for robot in robots:
        fig, axes = C.figure(1, 2, width=max(6.0, 0.6 * len(main)), height=4.2)
        _panels(axes[0][0], axes[1][0], rows, robot, main)
        path = out / f"compare_{robot}.png"
        C.save_figure(fig, path)
        written.append(path)
    if ablations:
        fig, axes = C.figure(len(robots), 2, width=max(6.0, 0.6 * len(ablations)), height=4.2)
        for j, robot in enumerate(robots):
            _panels(axes[0][j], axes[1][j], rows, robot, ablations)
        path = out / "compare_ablations.png"
        C.save_figure(fig, path)
        written.append(path)
    return written


def _panels(ax_time: Any, ax_checks: Any, rows: list[dict[str, Any]], robot: str, configs: list[str]) -> None:
    """Time per query (box plot, success rate on top) and median collision checks for ``configs``."""
    data = [[max(float(r["time_s"]) * 1e3, 1e-3) for r in rows if r["robot"] == robot and r["config"] == c]
            for c in configs]
    keep = [i for i, d in enumerate(data) if d]
    labels = [_LABELS.get(configs[i], configs[i]) for i in keep]
    ax = ax_time
    ax.boxplot([data[i] for i in keep], whis=(5, 95), showfliers=True)
    ax.set_xticks(range(1, len(keep) + 1), labels, rotation=40, ha="right", fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("planning time (ms), whiskers p5-p95")
    ax.set_title(f"{robot}: time per query (green: success rate)")
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi * 8)  # head-room for the success labels
    ax.grid(True, axis="y", alpha=0.3)
    for pos, i in enumerate(keep, start=1):
        sel = [r for r in rows if r["robot"] == robot and r["config"] == configs[i]]
        rate = sum(r["status"] == "SUCCESS" for r in sel) / len(sel)
        ax.annotate(f"{100 * rate:.0f}%", (pos, 0.98), xycoords=("data", "axes fraction"), ha="center",
                    va="top", fontsize=7, color="tab:green")
    ax = ax_checks
    med = [C.median(float(r["collision_checks"]) for r in rows if r["robot"] == robot and r["config"] == configs[i])
           for i in keep]
    ax.bar(range(1, len(keep) + 1), [max(m, 1.0) for m in med], color="tab:orange")
    for pos, m in enumerate(med, start=1):
        ax.annotate(f"{m:.0f}", (pos, max(m, 1.0)), ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(1, len(keep) + 1), labels, rotation=40, ha="right", fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("median collision checks")
    ax.set_ylim(bottom=1.0)
    ax.set_title(f"{robot}: collision checks per query")
    ax.grid(True, axis="y", alpha=0.3)
