"""``servoplan bench ompl-user``: the Lazy PRM as a plain OMPL planner in a user's own problem, beside OMPL's
RRTConnect and PRM in the same process.

Each map is what a new OMPL user writes: a ``RealVectorStateSpace`` over [-1, 1]^d, a Python validity function
(``si.setStateValidityChecker(fn)``), ``og.SimpleSetup`` with a start and a goal state, and
``LazyPRM(si)`` / ``og.RRTConnect(si)`` / ``og.PRM(si)`` with their defaults. The maps:

- ``wall2d``: a wall across the square (|x| <= 0.05) with a gap (|y| <= 0.2); start and goal on either side, above
  the gap, so the straight motion is blocked.
- ``boxes2d``: 12 random axis-aligned boxes (seeded); start and goal near opposite corners.
- ``free2d``: OMPL's own Python test environment (``tests/pytests/geo_env.py``): a free square, start (-0.5, -0.5),
  goal (0.5, 0.5), a validity check that sleeps 1 ms.
- ``wall3d``: a wall (|x| <= 0.05) with a square hole (|y|, |z| <= 0.25) in the cube.
- ``boxes3d``: 16 random boxes in the cube.

Per map and planner:

- *first solve*: the first ``solve`` in a fresh Python process (modules imported before the clock starts; what
  the planner imports or warms up on first use is inside), median over ``--first-runs`` processes, and the
  planner's construction before it (*first construction*: the Lazy PRM loads its compiled kernels there, once per
  process, ``kernels.load``);
- *cold solve*: a new planner per solve on the map's ``SpaceInformation`` (median over ``--repeats``, interleaved
  by planner);
- *new goal*: a second goal on the kept planner (``clearQuery`` and a new goal state: the Lazy PRM keeps its
  roadmap and validity flags, OMPL's PRM its roadmap; RRTConnect starts over, it keeps nothing);
- *validity calls* per cold solve (a counting wrapper around the map's function; on ``free2d`` counted on the
  same map without the sleep).

``lazyprm`` runs with its compiled kernels (this process loads them first; its fresh processes load them at the
first construction, ``SERVOPLAN_COMPILED=1``: numba's start-up is that construction's time), as a script does that
called ``load_kernels()`` or has solved for ``kernels.USER_SPACE_LOAD_AFTER_S``. ``lazyprm_numpy`` is the same
planner with them switched off (``kernels.switched_off`` here, ``SERVOPLAN_COMPILED=0`` in its fresh processes): what
a new script's ``LazyPRM(si)`` runs until then. The two rows say when the kernels pay.

Every solve runs under ``ob.timedPlannerTerminationCondition(budget)``, which has no thread, so the times are the
planners' own; what a user's ``ss.solve(seconds)`` adds (OMPL's termination-condition thread, the same for every
planner) is measured beside them on RRTConnect (``thread_floor``). Every returned path is re-checked with the map's
validity function at a tenth of the space's longest valid segment (uncounted). Ratios are against RRTConnect in the
same run. Writes ``ompl_user.csv``, ``ompl_user.png`` and ``ompl_user.md`` under ``--out`` and a JSON summary on
stdout.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.bench.report import write_report

HELP = "the Lazy PRM as a plain OMPL planner on a user's 2-D/3-D maps vs RRTConnect and PRM"
EPILOG = """examples:
  servoplan bench ompl-user --quick      every map, few repeats
  servoplan bench ompl-user              the figures in docs/benchmarks/ompl_user.md
"""

#: the Lazy PRM run with its compiled kernels switched off
NUMPY = "lazyprm_numpy"
PLANNERS = ("lazyprm", NUMPY, "rrtconnect", "prm")
MAPS = ("wall2d", "boxes2d", "free2d", "wall3d", "boxes3d")
#: the sleep of ``free2d``'s validity check (OMPL's geo_env.py)
SLEEP_S = 0.001


@dataclass
class UserMap:
    """One user problem: the validity rule (numpy-free, as a user writes it), the dimension, start and two goals."""

    name: str
    dim: int
    valid: Callable[[tuple[float, ...]], bool]
    start: tuple[float, ...]
    goal: tuple[float, ...]
    goal2: tuple[float, ...]
    sleep: float = 0.0


def _wall(dim: int) -> Callable[[tuple[float, ...]], bool]:
    def valid(q: tuple[float, ...]) -> bool:
        if abs(q[0]) > 0.05:
            return True
        if dim == 2:
            return abs(q[1]) <= 0.2
        return abs(q[1]) <= 0.25 and abs(q[2]) <= 0.25

    return valid


def _boxes(dim: int, count: int, seed: int, keep_free: list[tuple[float, ...]]) -> Callable[[tuple[float, ...]],
                                                                                              bool]:
    rng = np.random.default_rng(seed)
    boxes: list[tuple[list[float], list[float]]] = []
    while len(boxes) < count:
        c = rng.uniform(-0.8, 0.8, dim)
        h = rng.uniform(0.05, 0.18, dim)
        lo, hi = (c - h).tolist(), (c + h).tolist()
        if any(all(lo[i] - 0.05 <= p[i] <= hi[i] + 0.05 for i in range(dim)) for p in keep_free):
            continue
        boxes.append((lo, hi))

    def valid(q: tuple[float, ...]) -> bool:
        return not any(all(lo[i] <= q[i] <= hi[i] for i in range(dim)) for lo, hi in boxes)

    return valid


def user_map(name: str) -> UserMap:
    """The map ``name`` of ``MAPS``."""
    if name == "wall2d":
        return UserMap(name, 2, _wall(2), (-0.8, 0.6), (0.8, 0.6), (0.7, -0.7))
    if name == "wall3d":
        return UserMap(name, 3, _wall(3), (-0.8, 0.6, 0.5), (0.8, 0.6, 0.5), (0.7, -0.6, -0.6))
    if name == "boxes2d":
        ends = [(-0.9, -0.9), (0.9, 0.9), (0.9, -0.9)]
        return UserMap(name, 2, _boxes(2, 12, 7, ends), *ends)
    if name == "boxes3d":
        ends = [(-0.9, -0.9, -0.9), (0.9, 0.9, 0.9), (0.9, -0.9, 0.9)]
        return UserMap(name, 3, _boxes(3, 16, 11, ends), *ends)
    if name == "free2d":
        return UserMap(name, 2, lambda q: True, (-0.5, -0.5), (0.5, 0.5), (0.5, -0.5), sleep=SLEEP_S)
    raise ValueError(f"unknown map {name!r} (known: {', '.join(MAPS)})")


class Counter:
    """The map's validity function as OMPL calls it (a state), counting calls; ``sleep`` s per call."""

    def __init__(self, m: UserMap, sleep: float) -> None:
        self.m, self.sleep, self.calls = m, sleep, 0

    def __call__(self, state: Any) -> bool:
        self.calls += 1
        if self.sleep:
            time.sleep(self.sleep)
        return self.m.valid(tuple(state[i] for i in range(self.m.dim)))


def space_information(m: UserMap, sleep: float | None = None) -> tuple[Any, Counter]:
    """The user's ``SpaceInformation`` over [-1, 1]^dim with the map's (counting) validity function."""
    from ompl import base as ob

    space = ob.RealVectorStateSpace(m.dim)
    bounds = ob.RealVectorBounds(m.dim)
    bounds.setLow(-1.0)
    bounds.setHigh(1.0)
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    counter = Counter(m, m.sleep if sleep is None else sleep)
    si.setStateValidityChecker(counter)
    si.setup()
    return si, counter


def make_planner(name: str, si: Any, seed: int) -> Any:
    """``LazyPRM(si)`` (seeded generator; ``lazyprm_numpy`` too, built where the kernels are off) or OMPL's planner,
    all with their defaults."""
    from ompl import geometric as og

    if name in ("lazyprm", NUMPY):
        from servoplan.planners.lazy_prm import LazyPRM

        return LazyPRM(si, rng=np.random.default_rng(seed))
    return {"rrtconnect": og.RRTConnect, "prm": og.PRM}[name](si)


def _state(si: Any, q: tuple[float, ...]) -> Any:
    s = si.allocState()
    for i, v in enumerate(q):
        s[i] = v
    return s


def path_ok(m: UserMap, si: Any, path: Any, start: tuple[float, ...], goal: tuple[float, ...],
            fine: bool = False) -> bool:
    """The path joins start to goal and every segment passes OMPL's own motion check (``si.checkMotion``: the
    ``DiscreteMotionValidator`` at the longest valid segment), or with ``fine`` is valid at a tenth of that
    (a stricter test that corner-clipping segments of any planner at OMPL's resolution fail)."""
    P = np.array([[s[i] for i in range(m.dim)] for s in path.getStates()], dtype=float)
    if P.shape[0] < 2 or not (np.allclose(P[0], start) and np.allclose(P[-1], goal)):
        return False
    if not fine:
        states = path.getStates()
        return all(si.checkMotion(a, b) for a, b in zip(states[:-1], states[1:], strict=True))
    step = si.getStateSpace().getLongestValidSegmentLength() / 10.0
    for a, b in zip(P[:-1], P[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        for t in np.linspace(0.0, 1.0, n + 1):
            if not m.valid(tuple((a + t * (b - a)).tolist())):
                return False
    return True


def solve(ss: Any, budget: float) -> tuple[float, float, bool]:
    """(wall s, CPU s of this process, exact solution) of one solve within ``budget`` s, under a termination
    condition without a thread (``ob.timedPlannerTerminationCondition(budget)``): the planner's own time.
    ``ss.solve(seconds)`` adds OMPL's condition thread, ~0.1 or ~1.2 ms a solve whatever the planner
    (``thread_floor`` measures it)."""
    from ompl import base as ob

    ptc = ob.timedPlannerTerminationCondition(budget)
    c0, t0 = time.process_time(), time.perf_counter()
    status = ss.solve(ptc)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dt, cpu, status.getStatus() == ob.PlannerStatus.PlannerStatusType.EXACT_SOLUTION


def thread_floor(m: UserMap, si: Any, budget: float, repeats: int = 30) -> dict[str, float]:
    """What ``ss.solve(seconds)`` costs on top of the planner: RRTConnect on ``m`` solved ``repeats`` times each
    way, interleaved (``ss.solve(budget)``, whose termination condition runs a thread, and ``solve``'s
    thread-free condition); medians (s)."""
    from ompl import geometric as og

    with_thread, without = [], []
    for r in range(repeats):
        for threaded in ((True, False) if r % 2 == 0 else (False, True)):
            ss = og.SimpleSetup(si)
            ss.setStartAndGoalStates(_state(si, m.start), _state(si, m.goal))
            ss.setPlanner(og.RRTConnect(si))
            if threaded:
                t0 = time.perf_counter()
                ss.solve(budget)
                with_thread.append(time.perf_counter() - t0)
            else:
                without.append(solve(ss, budget)[0])
    a, b = statistics.median(with_thread), statistics.median(without)
    return {"threaded_s": a, "thread_free_s": b, "floor_s": a - b}


def cold_and_new_goal(m: UserMap, planner: str, seed: int, budget: float, si: Any,
                      counter: Counter) -> dict[str, Any]:
    """One cold solve to ``goal`` with a new planner, then a new goal ``goal2`` on the same planner (``lazyprm_numpy``:
    with the kernels switched off)."""
    from ompl import geometric as og

    from servoplan.planners.lazy_prm import kernels

    with kernels.switched_off() if planner == NUMPY else contextlib.nullcontext():
        ss = og.SimpleSetup(si)
        ss.setStartAndGoalStates(_state(si, m.start), _state(si, m.goal))
        p = make_planner(planner, si, seed)
        ss.setPlanner(p)
        c0 = counter.calls
        cold_s, cold_cpu, ok = solve(ss, budget)
        calls = counter.calls - c0
        valid = ok and path_ok(m, si, ss.getSolutionPath(), m.start, m.goal)
        fine = ok and path_ok(m, si, ss.getSolutionPath(), m.start, m.goal, fine=True)
        direct = bool(getattr(getattr(p, "stats", None), "direct", False))
        ss.getProblemDefinition().clearSolutionPaths()
        ss.setStartAndGoalStates(_state(si, m.start), _state(si, m.goal2))
        if planner == "rrtconnect":
            p.clear()  # it keeps nothing useful for a new goal: a fresh tree
        else:
            p.clearQuery()
        c1 = counter.calls
        new_s, new_cpu, ok2 = solve(ss, budget)
        new_calls = counter.calls - c1
        valid2 = ok2 and path_ok(m, si, ss.getSolutionPath(), m.start, m.goal2)
    return {"cold_s": cold_s, "cold_cpu_s": cold_cpu, "cold_ok": ok, "cold_valid": valid, "cold_fine": fine,
            "cold_calls": calls, "direct": direct, "new_goal_s": new_s, "new_goal_cpu_s": new_cpu, "new_goal_ok": ok2,
            "new_goal_valid": valid2, "new_goal_calls": new_calls}


_FIRST = """
import json, sys, time
import numpy as np
from ompl import base as ob, geometric as og, util as ou
ou.setLogLevel(ou.LogLevel.LOG_WARN)
from servoplan.bench import ompl_user as U
from servoplan.planners import lazy_prm  # noqa: F401 (imported, as a user's script imports it)
m = U.user_map(sys.argv[1])
si, counter = U.space_information(m)
ss = og.SimpleSetup(si)
ss.setStartAndGoalStates(U._state(si, m.start), U._state(si, m.goal))
t0 = time.perf_counter()
ss.setPlanner(U.make_planner(sys.argv[2], si, 0))
built = time.perf_counter() - t0
before = "scipy" in sys.modules
dt, cpu, ok = U.solve(ss, float(sys.argv[3]))
print(json.dumps({"first_s": dt, "first_cpu_s": cpu, "ok": ok, "scipy": not before and "scipy" in sys.modules,
                  "construct_s": built, "numba": "numba" in sys.modules}))
"""


def first_solve(map_name: str, planner: str, budget: float) -> dict[str, Any]:
    """The first solve of ``planner`` on ``map_name`` in a fresh process (which loads the Lazy PRM's kernels at its
    first construction, except for ``lazyprm_numpy``)."""
    env = {**os.environ, "SERVOPLAN_COMPILED": "0" if planner == NUMPY else "1"}
    proc = subprocess.run([sys.executable, "-c", _FIRST, map_name, planner, str(budget)], capture_output=True,
                          text=True, timeout=300, stdin=subprocess.DEVNULL, env=env)
    line = next((x for x in proc.stdout.splitlines() if x.startswith("{")), None)
    if proc.returncode != 0 or line is None:
        raise RuntimeError(f"first-solve process failed for {map_name}/{planner}: {proc.stderr[-400:]}")
    return json.loads(line)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the bench."""
    parser.add_argument("--maps", default=",".join(MAPS), help=f"comma-separated maps (default: all of {MAPS})")
    parser.add_argument("--repeats", type=int, default=None, help="cold solves per map and planner (default 30; "
                                                                  "quick 4; free2d with its sleep: a third)")
    parser.add_argument("--first-runs", type=int, default=None, help="fresh processes per first solve (default 3; "
                                                                     "quick 1)")
    parser.add_argument("--time", type=float, default=5.0, help="time budget per solve, s (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="first seed of the Lazy PRM's generator and OMPL's")


def run(args: argparse.Namespace) -> int:
    """Run the bench, write the outputs, print the JSON summary."""
    from ompl import util as ou

    from servoplan.bench import common as C
    from servoplan.cli import emit_json
    from servoplan.contract.errors import InvalidRequest

    C.quiet_ompl()
    maps = [x.strip() for x in args.maps.split(",") if x.strip()]
    for name in maps:
        if name not in MAPS:
            raise InvalidRequest(f"unknown map {name!r} (known: {', '.join(MAPS)})", field="maps")
    repeats = args.repeats or (4 if args.quick else 30)
    first_runs = args.first_runs or (1 if args.quick else 3)
    if not (1 <= repeats <= 10_000 and 1 <= first_runs <= 100):
        raise InvalidRequest("repeats in [1, 10000], first-runs in [1, 100]", field="repeats")
    ou.RNG.setSeed(int(args.seed) % 0xFFFFFFFE + 1)
    from servoplan.planners.lazy_prm import kernels, load_kernels

    load_kernels()  # the lazyprm rows' kernels (lazyprm_numpy switches them off)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    total = len(maps) * len(PLANNERS)
    with C.progress(total, "ompl-user") as advance:
        for name in maps:
            m = user_map(name)
            reps = max(1, repeats // 3) if m.sleep else repeats
            runs: dict[str, list[dict[str, Any]]] = {p: [] for p in PLANNERS}
            counts: dict[str, list[dict[str, Any]]] = {p: [] for p in PLANNERS}
            si, counter = space_information(m)
            si0, counter0 = space_information(m, sleep=0.0)  # the same map without the sleep: call counts
            for r in range(reps):
                order = PLANNERS if r % 2 == 0 else PLANNERS[::-1]
                for p in order:
                    runs[p].append(cold_and_new_goal(m, p, args.seed + r, args.time, si, counter))
                    if m.sleep:
                        counts[p].append(cold_and_new_goal(m, p, args.seed + r, args.time, si0, counter0))
            for p in PLANNERS:
                firsts = [first_solve(name, p, args.time) for _ in range(first_runs)]
                rs, cs = runs[p], counts[p] or runs[p]
                rows.append({
                    "map": name, "dim": m.dim, "planner": p, "runs": len(rs),
                    "first_s": statistics.median(f["first_s"] for f in firsts),
                    "first_construct_s": statistics.median(f["construct_s"] for f in firsts),
                    "first_imports_scipy": any(f["scipy"] for f in firsts),
                    "first_loads_numba": any(f["numba"] for f in firsts),
                    "first_cpu_s": statistics.median(f["first_cpu_s"] for f in firsts),
                    "cold_s": statistics.median(x["cold_s"] for x in rs),
                    "cold_cpu_s": statistics.median(x["cold_cpu_s"] for x in rs),
                    "new_goal_s": statistics.median(x["new_goal_s"] for x in rs),
                    "new_goal_cpu_s": statistics.median(x["new_goal_cpu_s"] for x in rs),
                    "cold_calls": statistics.median(x["cold_calls"] for x in cs),
                    "new_goal_calls": statistics.median(x["new_goal_calls"] for x in cs),
                    "solved": sum(x["cold_ok"] for x in rs) / len(rs),
                    "valid_paths": sum(x["cold_valid"] + x["new_goal_valid"] for x in rs),
                    "returned_paths": sum(x["cold_ok"] + x["new_goal_ok"] for x in rs),
                    "fine_valid_cold": sum(x["cold_fine"] for x in rs),
                    "direct": sum(x["direct"] for x in rs),
                })
                advance()
    m0 = user_map(maps[0])
    floor = thread_floor(m0, space_information(m0)[0], args.time, repeats)
    base = {r["map"]: r for r in rows if r["planner"] == "rrtconnect"}
    for r in rows:
        b = base[r["map"]]
        r["cold_vs_rrtconnect"] = C.ratio(r["cold_s"], b["cold_s"])
        r["new_goal_vs_rrtconnect"] = C.ratio(r["new_goal_s"], b["new_goal_s"])
        r["cold_cpu_vs_rrtconnect"] = C.ratio(r["cold_cpu_s"], b["cold_cpu_s"])
        r["new_goal_cpu_vs_rrtconnect"] = C.ratio(r["new_goal_cpu_s"], b["new_goal_cpu_s"])
        r["calls_vs_rrtconnect"] = C.ratio(r["cold_calls"], b["cold_calls"])
    out = Path(args.out)
    C.write_csv(out / "ompl_user.csv", rows)
    _plot(rows, maps, out / "ompl_user.png")
    table = C.markdown_table(
        ["map", "planner", "first construction (ms)", "first solve (ms)", "cold (ms)", "cold / RRTConnect",
         "cold CPU / RRTConnect",
         "new goal (ms)", "new goal / RRTConnect", "new goal CPU / RRTConnect", "validity calls (cold)",
         "calls / RRTConnect", "solved", "paths passing checkMotion", "cold paths valid at 1/10"],
        [[r["map"], r["planner"], 1e3 * r["first_construct_s"], 1e3 * r["first_s"], 1e3 * r["cold_s"],
          r["cold_vs_rrtconnect"],
          r["cold_cpu_vs_rrtconnect"], 1e3 * r["new_goal_s"], r["new_goal_vs_rrtconnect"],
          r["new_goal_cpu_vs_rrtconnect"], r["cold_calls"], r["calls_vs_rrtconnect"], f"{100 * r['solved']:.0f} %",
          f"{r['valid_paths']} / {r['returned_paths']}", f"{r['fine_valid_cold']} / {r['runs']}"] for r in rows],
        digits=3)
    body = (
        "# The Lazy PRM as a plain OMPL planner\n\n"
        "`LazyPRM(si)` with no options on a user's `RealVectorStateSpace` over [-1, 1]^d and a Python validity "
        "function, in `og.SimpleSetup`, beside `og.RRTConnect(si)` and `og.PRM(si)` (defaults) in the same "
        "process. Every solve runs under `ob.timedPlannerTerminationCondition(budget)`, which has no thread: the "
        "times are the planners' own. A user's `ss.solve(seconds)` also starts OMPL's termination-condition "
        f"thread, the same for every planner: on `{maps[0]}`, RRTConnect took {1e3 * floor['threaded_s']:.3g} ms "
        f"that way against {1e3 * floor['thread_free_s']:.3g} ms (medians of {repeats}; the thread costs ~0.1 or "
        "~1.2 ms a solve, at random). "
        "First solve: the first `solve` in a fresh process (median of "
        f"{first_runs}), after the planner's construction (first construction: the Lazy PRM loads its compiled "
        f"kernels there, once per process); cold: a new planner per solve (median of {repeats}, interleaved; "
        "`free2d`, whose check "
        "sleeps 1 ms, a third as many); new goal: a second goal on the kept planner (RRTConnect cleared). "
        "`lazyprm` runs with its compiled kernels (its fresh processes load them at the first construction), as a "
        "script does after `load_kernels()` or once its solves have taken "
        f"`kernels.USER_SPACE_LOAD_AFTER_S` ({kernels.USER_SPACE_LOAD_AFTER_S:g} s); `lazyprm_numpy` with them "
        "switched off (`SERVOPLAN_COMPILED=0` in its fresh processes): what a new script's `LazyPRM(si)` runs "
        "until then. "
        "Validity calls: median per cold solve (on `free2d` counted without the sleep). Times are wall-clock "
        "medians; the CPU ratios (this process's CPU time) are the steadier figure on shared cores. Every returned "
        "path is re-checked with OMPL's own `si.checkMotion` (the resolution every planner here certifies: the "
        "space's longest valid segment), and the cold paths also at a tenth of it (corner clipping between "
        "OMPL's check points, any planner).\n\n"
        + table + f"\n\nTargets: first solve <= 50 ms, cold <= 2x RRTConnect, new goal <= 0.5x RRTConnect, "
        "validity calls on free and easy maps <= RRTConnect's. Wall time of the run "
        f"{time.perf_counter() - t0:.0f} s.\n"
    )
    lazy_rows = [line for line in table.splitlines()[2:] if "| lazyprm" in line]
    write_report(out, "ompl_user", body, summary="\n".join(table.splitlines()[:2] + lazy_rows))
    emit_json({"bench": "ompl-user", "ss_solve_thread": floor, "rows": [{k: r[k] for k in (
        "map", "planner", "first_s", "cold_s", "new_goal_s", "cold_calls", "cold_vs_rrtconnect",
        "new_goal_vs_rrtconnect", "calls_vs_rrtconnect", "solved", "valid_paths", "returned_paths")} for r in rows]})
    bad = any(r["valid_paths"] != r["returned_paths"] for r in rows)
    return 1 if bad else 0


def _plot(rows: list[dict[str, Any]], maps: list[str], path: Path) -> None:
    from servoplan.bench import common as C

    fig, axes = C.figure(ncols=2, width=5.6, height=3.8)
    x = np.arange(len(maps))
    width = 0.8 / len(PLANNERS)
    for j, p in enumerate(PLANNERS):
        by = {r["map"]: r for r in rows if r["planner"] == p}
        axes[0][0].bar(x + j * width, [1e3 * by[mp]["cold_s"] for mp in maps], width, label=p)
        axes[0][1].bar(x + j * width, [by[mp]["cold_calls"] for mp in maps], width, label=p)
    for ax, label in ((axes[0][0], "cold solve, median (ms)"), (axes[0][1], "validity calls per cold solve")):
        ax.set_xticks(x + width * (len(PLANNERS) - 1) / 2, maps)
        ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
    C.save_figure(fig, path)


__all__ = ["MAPS", "NUMPY", "PLANNERS", "UserMap", "make_planner", "path_ok", "space_information", "user_map"]
