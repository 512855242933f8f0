"""``servoplan bench mbm``: MotionBenchMaker (UR5, Panda) with mesh robots: Lazy PRM vs OMPL planners, checker speed.

Problems: ``bench/data/mbm`` (vendored, see its README: 1 400 problem files, 2 robots x 7 scenarios x 100;
relative robot paths resolve against each file's folder). Per robot and scenario ``--per-scenario N``
problems are drawn from the default set with ``numpy.random.default_rng(--seed)`` (N = 100: all of them, in order).

Every planner (our ``lazyprm`` and OMPL's ``rrtconnect``, ``prm``, ``bitstar``, ...) runs through
``servoplan.planners.api.plan`` on the same checker: the plan API's default (the sphere stage in front of coal,
exact mesh verdicts; ``--checker mesh``: the staged mesh checker ``FastCollisionChecker``) with motion checks at
``MOTION_STEP`` = 0.005 rad (max-norm grid, finer where a planner asks for less; our Lazy PRM runs with its
default options, ``planner_fields``: its accepted paths are certified at its ``certify_step``, 0.002 rad); the
returned path (after the API's smoothing) is then
**re-checked densely** with servoplan's default exact checker (``CollisionChecker()``: coal's broad phase, then
every pair it leaves; the plain all-pairs checker's verdicts) at every point of the 0.005 rad grid of every
segment (``recheck_checker``, ``recheck_path``).

``--per-scenario 100`` runs every problem the index lists: the ``invalid`` ones (start or goal not valid on the
exact checker) become rows of status ``INVALID_PROBLEM``, counted apart. ``--peer vamp`` adds VAMP's RRTConnect
(``bench/vamp_peer.py``) on the same problems in the same process when ``import vamp`` works, its simplified
paths re-checked the same way, and a side-by-side table per scenario (success, median plan and simplify time,
colliding paths, time ratio); without VAMP the bench prints (stderr) and records that it skipped it. The rows keep
the Lazy PRM's stage clocks, so the document says where its time goes.

``--checker-only`` runs the checker micro-benchmark alone: per robot >= ``--configs`` configurations from the
MBM problems (starts, goals, uniform samples, samples near the goals and starts), each checked by the plain
mesh checker (baseline), the default broad-phase ``CollisionChecker`` and the fast checker (one at a time and
batched); reports us per configuration, ratios and disagreements, plus motion checks (first collision on the
0.01 rad grid) with their agreement. The planner run includes it unless ``--no-checker``.

Outputs under ``--out``: ``mbm_runs.csv``, ``mbm_summary.csv``, ``mbm_checker.csv``, ``mbm_<robot>.log`` (OMPL
benchmark log), ``mbm_success.png``, ``mbm_time.png``, ``mbm_checker.png``, ``mbm.md``; with ``--peer vamp``
``mbm_vamp.csv`` and ``mbm_vamp.png`` (per scenario: success and time, ours vs VAMP, log scale); ``mbm_stages.csv``
(Lazy PRM stage shares). ``mbm_runs.csv`` is rewritten every 25 problems during a run, ``mbm_runs.jsonl`` gets
every row as it is made.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.bench.common import (
    PlannerRuns,
    Run,
    markdown_table,
    median,
    percentile,
    progress,
    write_csv,
    write_ompl_log,
)
from servoplan.bench.report import write_report
from servoplan.contract.errors import InvalidRequest

log = logging.getLogger(__name__)

HELP = "MotionBenchMaker UR5/Panda: Lazy PRM vs OMPL planners on the default exact checker; checker micro-bench"
EPILOG = """examples:
  servoplan bench mbm --checker-only                       checker micro-bench (plain vs fast), both robots
  servoplan bench mbm --per-scenario 5 --time 10           5 problems per scenario, 4 planners, both robots
  servoplan bench mbm --robot panda --scenario cage --per-scenario 10
  nice -n 10 servoplan bench mbm --per-scenario 100 --time 10   the full 1 400-problem run (hours on 2 cores)
  servoplan bench mbm --per-scenario 100 --planners lazyprm --peer vamp --no-checker
                                                           every problem: Lazy PRM beside VAMP (if it imports)
"""

ROBOTS = ("ur5", "panda")
SCENARIOS = ("table_pick", "table_under_pick", "box", "bookshelf_small", "bookshelf_tall", "bookshelf_thin", "cage")
PLANNERS = ("lazyprm", "rrtconnect", "prm", "bitstar")
#: motion-check grid of every planner in this bench, and of the dense re-check (rad, max-norm)
MOTION_STEP = 0.005
#: VAMP's published RRT-Connect median planning times on MBM (theirs: SIMD sphere checker, Ryzen 9 7950X)
VAMP_MEDIAN_S = {"ur5": 39e-6, "panda": 35e-6}
#: the issue's reference: OMPL RRTConnect + a plain Python mesh checker, 10 problems/scenario, 10 s
REFERENCE = {"ur5": {"solved": 55, "runs": 70, "median_s": 0.87}, "panda": {"solved": 64, "runs": 70, "median_s": 0.44}}


#: the vendored MotionBenchMaker data (problems, index, robots; licences and attribution in its README)
DATA_DIR = Path(__file__).resolve().parent / "data" / "mbm"


DEFAULT_CHECKER_NOTE = """\
Every planner here runs on the default checker (`factory.default_checker`): the sphere stage
(`robot/checking/spheres.py`) in front of coal. Conservative sphere covers of every link (every mesh vertex inside,
a tested bound on the faces), a numba kernel over blocks of 8 configurations, free tables for robot-robot pairs with
one or two joints between them (`robot/checking/pair_tables.py`), and coal on the pairs the spheres leave undecided
(on the meshes' convex hulls first): its verdicts are the exact checker's. The staged mesh checker and how it stays
exact: `--checker`."""

NOTES = """\
`servoplan.robot.checking.mesh.FastCollisionChecker` subclasses `CollisionChecker` (same geometry model, pairs,
limits, static base test, API) and changes only how a verdict is reached:

- **Exact test**: stages of one C++ call each, each stopping at
  its first collision: *hull proofs* (every mesh replaced by the convex hull of its vertices, every pair with a
  1e-4 m margin: no hull pair that close proves every mesh pair apart; ~93 % of the UR5's free MBM
  configurations, ~99 % of the Panda's), *exact obstacle pairs* on OBB-tree copies of the meshes (same
  triangles, ~2x cheaper than Pinocchio's OBBRSS trees against primitives), *hull self pairs*, then *exact self
  pairs* on the original meshes; the order adapts to the recent share of free verdicts, and every order covers
  every live pair. Profiling showed FK and placements cost < 1 us; the narrow phase of mesh pairs near contact
  (base/upper arm, the gripper meshes of 40k triangles) was the whole cost. Pairs whose bodies share a parent
  joint are decided once.
  Motion checks walk the reference's grid (`n = ceil(max|q1 - q0| / step)`) from q0 (`first_collision`, hence
  the same first colliding point) or in bisection order (`check_motion`). Every verdict is the plain checker's:
  0 disagreements above and in `tests/robot/checking/test_mesh.py` (>= 20 000 MBM configurations + motions,
  both robots). Coal's SaP manager is not offered: it missed 5 of ~4 200 real contacts (up to 7.45 mm).
- **Sphere proxies** (`servoplan.robot.checking.proxy`), fitted automatically: every triangle of a link mesh is covered
  (long triangles are split at the midpoint of their longest edge first, then triangles are clustered
  top-down, each cluster bounded by the sphere through its farthest vertex; a sphere is convex so it contains
  each triangle whose vertices it contains, and coal tests meshes as triangle soups, so covering the triangles
  is enough). Three levels: one sphere per geometry, up to 16 (robot-robot pairs) and up to 48 (obstacle
  pairs). Obstacles stay exact (box, cylinder, sphere, half-space signed distances; bounding spheres for
  meshes). Proxy distance > 1e-4 m certifies a pair free; otherwise `pin.computeCollision` runs on that pair
  only, cheapest first (primitives, then meshes by triangle count), recently colliding pairs before all.
- **Lipschitz bound for step skipping**: for a point p fixed to joint k and a revolute ancestor joint j,
  `|dp/dq_j| = dist(p, axis_j) <= |p - o_j| <= sum_{m=j+1..k} |t_m| + |c|` (t_m = joint-placement
  translations along the chain, c = p in joint k's frame; for j = k the exact distance to the axis), 1 for a
  prismatic joint; a geometry's bound adds its sphere radii. Along the straight joint-space segment a point
  moves at most `sum_j L_j |q1_j - q0_j|` per unit of the segment parameter, and for a robot-robot pair only
  the joints that are not common ancestors of both bodies count. So a configuration whose pair distance
  bounds are `d_p` certifies every point within `|t| < min_p (d_p - margin) / (L_p . |q1 - q0|)`; each pair
  also keeps its own ball, and exact `computeDistance` values refine the bounds where the proxies touch.
- **Measured, honestly**: on this machine the NumPy proxy pipeline costs more per configuration (table column
  *proxies*) than the C++ broad phase it would prune, because several MBM link pairs are permanently within
  1-3 cm of each other (UR5 base/upper arm, forearm/wrist 2, shoulder/pedestal; Panda link 5/link 7) where no
  sphere cover separates them, so the exact test runs anyway; and the Lipschitz balls near the shelves are a
  few grid steps wide. The proxy path and step skipping (`FastOptions(skip_steps=True)`,
  `is_valid_batch_proxies`) are therefore off by default; they are exact and tested. The speed-up of the
  default path comes from the C++ broad phase (the same family as `CollisionChecker()`'s default), so the
  *fast* and *default* columns are close. Also tried: dropping pairs whose relative pose depends on one joint
  and that a Lipschitz-margined 1-D distance sweep proves can never touch (9 of 196 UR5 pairs, 7 of 91 Panda
  pairs): exact, but only ~5 % faster, not kept. The remaining cost is the narrow phase of link pairs whose
  relative pose depends on two or more joints and that stay within a few cm (UR5 base/upper arm: 6-16 mm) —
  which the hull proofs and OBB copies of the default path now address."""


def default_mbm_dir() -> Path:
    """``$SERVOPLAN_MBM``, else the vendored data next to this module (``bench/data/mbm``)."""
    env = os.environ.get("SERVOPLAN_MBM")
    if env:
        return Path(env)
    return DATA_DIR


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The bench's options (``--quick`` and ``--out`` are added by ``servoplan bench``)."""
    p.add_argument("--robot", choices=(*ROBOTS, "all"), default="all", help="robot (default: both)")
    p.add_argument("--scenario", default="all", help=f"one of {', '.join(SCENARIOS)} (default: all)")
    p.add_argument("--per-scenario", type=int, default=5, help="problems per robot and scenario (1..100, default 5)")
    p.add_argument("--time", type=float, default=10.0, help="time limit per planner run, s (default 10)")
    p.add_argument("--planners", default=",".join(PLANNERS), help="comma-separated planner names")
    p.add_argument("--seed", type=int, default=1, help="problem-sampling and planner seed (default 1)")
    p.add_argument("--checker-only", action="store_true", help="only the checker micro-benchmark")
    p.add_argument("--no-checker", action="store_true", help="skip the checker micro-benchmark")
    p.add_argument("--configs", type=int, default=20_000, help="micro-bench configurations per robot (default 20000)")
    p.add_argument("--mbm-dir", default=None, help="the MBM folder (default: $SERVOPLAN_MBM, else bench/data/mbm)")
    p.add_argument("--from-runs", default=None, metavar="JSONL",
                   help="rebuild the tables from a runs file (mbm_runs.jsonl) instead of planning")
    p.add_argument("--checker", choices=CHECKERS, default="default",
                   help="the planners' checker: default = the plan API's default checker (the sphere stage, "
                        "$SERVOPLAN_CHECKER honoured; default), mesh = FastCollisionChecker")
    p.add_argument("--peer", choices=("none", "vamp"), default="none",
                   help="also run a peer planner on the same problems: vamp = VAMP's RRTConnect when `import vamp` "
                        "works (its paths re-checked on the exact meshes); skipped with a note otherwise")


# ---------------------------------------------------------------------------------------------------------------
# problems


def problem_ids(mbm: Path, robot: str, scenario: str, n: int, seed: int) -> list[str]:
    """``n`` ids of the default set of ``robot``/``scenario`` (seeded sample; all, in order, for n >= 100)."""
    index = json.loads((mbm / "index.json").read_text())
    entry = index.get("robots", {}).get(robot, {}).get("scenarios", {}).get(scenario, {})
    ids = entry.get("default") if isinstance(entry, dict) else None
    if not ids:
        ids = sorted(p.stem for p in (mbm / robot / scenario).glob("*.json"))
    ids = [str(i) for i in ids]
    if n >= len(ids):
        return ids
    rng = np.random.default_rng(seed)
    return sorted(rng.choice(ids, size=n, replace=False).tolist())


def listed_problems(mbm: Path, robot: str, scenario: str, n: int, seed: int) -> list[tuple[str, str | None]]:
    """``(id, None)`` for ``problem_ids``; with ``n >= 100`` every problem the index lists, the ``invalid`` ones
    (start or goal not valid on the exact checker) as ``(id, reason)`` so that a run reports them."""
    index = json.loads((mbm / "index.json").read_text())
    entry = index.get("robots", {}).get(robot, {}).get("scenarios", {}).get(scenario, {})
    invalid = {str(k): str(v) for k, v in (entry.get("invalid") or {}).items()} if isinstance(entry, dict) else {}
    out: list[tuple[str, str | None]] = [(pid, None) for pid in problem_ids(mbm, robot, scenario, n, seed)
                                         if pid not in invalid]
    if n >= 100:
        out += list(invalid.items())
    return sorted(out)


def load_problem(mbm: Path, robot: str, scenario: str, pid: str) -> tuple[dict[str, Any], Path]:
    """The problem JSON and its folder (the base for relative robot paths)."""
    path = mbm / robot / scenario / f"{pid}.json"
    return json.loads(path.read_text()), path.parent


# ---------------------------------------------------------------------------------------------------------------
# checkers through the plan API


#: the planners' checker: ``mesh`` = the staged mesh checker (``FastCollisionChecker``), ``default`` = the plan
#: API's own default (``servoplan.robot.checking.factory.default_checker``, ``$SERVOPLAN_CHECKER`` honoured)
CHECKERS = ("mesh", "default")


CHECKER_LABEL = {"mesh": "`FastCollisionChecker`",
                 "default": "default checker (`factory.default_checker`, `$SERVOPLAN_CHECKER` honoured)"}


class FastScenes:
    """The bench's checker hook: ``RoadmapCache``s whose scenes get the fast exact checker (``checker_factory``)
    and an OMPL motion validator at ``motion_step``; the planners, smoothing and statistics are the API's own.

    ``kind="default"`` leaves the checker to the plan API (its default checker), the rest unchanged."""

    def __init__(self, motion_step: float = MOTION_STEP, kind: str = "default") -> None:
        if kind not in CHECKERS:
            raise InvalidRequest(f"must be one of {', '.join(CHECKERS)}", field="checker")
        self.motion_step = motion_step
        self.kind = kind

    def checker(self, request: Any) -> Any:
        """The fast exact checker for ``request``'s robot and scene (``RoadmapCache``'s ``checker_factory``)."""
        from servoplan.robot.checking.mesh import FastCollisionChecker, FastOptions

        return FastCollisionChecker(request.robot, request.scene, fast=FastOptions(motion_step=self.motion_step))

    def cache(self) -> Any:
        """A fresh ``RoadmapCache`` (cold planners) that builds ``checker``s at ``motion_step``."""
        from servoplan.planners.api import RoadmapCache

        factory = self.checker if self.kind == "mesh" else None
        return RoadmapCache(checker_factory=factory, motion_step=self.motion_step)


def planner_fields(name: str, time_limit: float, seed: int) -> dict[str, Any]:
    """The request keys a bench run adds to a problem: planner, time and seed.

    Our Lazy PRM runs with its defaults (``LazyPRMOptions``: roadmap size, neighbours, search steps and its
    ``certify_step`` of 0.002 rad), as a user's request gets it: its paths are certified on a grid finer than the
    0.005 rad grid of the dense re-check, and the two grids share few points, so the re-check tests each path at
    configurations its certificate did not visit.
    """
    return {"planner": name, "allowed_planning_time": time_limit, "seed": seed}


def recheck_checker(req: Any) -> Any:
    """The dense re-check's checker: servoplan's default exact ``CollisionChecker`` (coal's broad phase, then the
    narrow phase of every pair it leaves; the plain all-pairs checker's verdicts, 0 disagreements in the checker
    table, ~4x faster), independent of the planners' ``FastCollisionChecker``."""
    from servoplan.robot.checking.exact import CollisionChecker

    return CollisionChecker(req.robot, req.scene)


def recheck_path(plain: Any, path: np.ndarray, step: float = MOTION_STEP) -> tuple[bool, int]:
    """Dense exact re-check of every segment with the plain checker: (all free, configurations checked)."""
    checks = 0
    if not plain.is_valid(path[0]):
        return False, 1
    for a, b in zip(path[:-1], path[1:], strict=True):
        m = plain.first_collision(a, b, step)
        checks += m.checks
        if not m.valid:
            return False, checks
    return True, checks


#: the planner name of VAMP's rows (its RRTConnect, ``bench/vamp_peer.py``)
VAMP = "vamp"


def _row_base(robot: str, scenario: str, pid: str, planner: str) -> dict[str, Any]:
    return {"robot": robot, "scenario": scenario, "problem": pid, "planner": planner, "status": "", "solved": False,
            "time_s": math.nan, "wall_s": math.nan, "cpu_s": math.nan, "plan_s": math.nan, "simplify_s": math.nan,
            "collision_checks": 0, "exact_configs": 0, "certified_points": 0, "path_nodes": 0,
            "path_length": math.nan, "recheck_ok": None, "recheck_checks": 0, "recheck_s": math.nan,
            "invalid_reason": ""}


def _recheck(row: dict[str, Any], plain: Any, path: np.ndarray, what: str) -> None:
    tr = time.perf_counter()
    ok, n = recheck_path(plain, path)
    row.update(recheck_ok=ok, recheck_checks=n, recheck_s=time.perf_counter() - tr)
    if not ok and row["planner"] != VAMP:
        log.error("path of %s collides under the dense re-check", what)


def _fast_counters(checker: Any) -> dict[str, int]:
    """The mesh checker's exact-configuration and certified-point counters (zeros for another checker)."""
    fc = getattr(checker, "fast_counters", None)
    js = fc.to_json() if fc is not None else {}
    return {"exact_configs": int(js.get("exact_configs", 0)), "certified": int(js.get("certified", 0))}


def vamp_row(runner: Any, req: Any, plain: Any, robot: str, scenario: str, pid: str) -> dict[str, Any]:
    """One VAMP run (``vamp_peer.VampRunner``) on ``req``'s problem, its simplified path re-checked on ``plain``."""
    row = _row_base(robot, scenario, pid, VAMP)
    t0 = time.perf_counter()
    res = runner.run(req.scene, scenario, req.start, req.goal)
    row.update(status=res["status"], solved=res["solved"], time_s=res["time_s"], plan_s=res["plan_s"],
               simplify_s=res["simplify_s"], wall_s=time.perf_counter() - t0, collision_checks=res["iterations"],
               left_out=res["skipped_obstacles"])
    if res["solved"]:
        path = np.asarray(res["path"], dtype=float)
        row.update(path_nodes=int(path.shape[0]),
                   path_length=float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()))
        _recheck(row, plain, path, f"vamp on {robot}/{scenario}/{pid}")
    return row


def run_planners(mbm: Path, robots: list[str], scenarios: list[str], per: int, time_limit: float,
                 planners: list[str], seed: int, partial: Path | None = None,
                 vamp: Any = None, checker: str = "default") -> list[dict[str, Any]]:
    """Plan every selected problem with every planner (and VAMP when ``vamp`` is the module); one row per run,
    dense re-check included.

    With ``per >= 100`` the index's ``invalid`` problems are listed too, as rows of status ``INVALID_PROBLEM``.
    ``partial``: a JSON-lines file that gets every row as soon as it exists (``--from-runs`` rebuilds the
    tables from it if a long run is interrupted); ``mbm_runs.csv`` beside it is rewritten every 25 problems.
    """
    from servoplan.planners.api import plan
    from servoplan.planners.lazy_prm import load_kernels
    from servoplan.planners.problem import PlanRequest

    load_kernels()  # set-up, as in a long-lived process: a fresh clone's first query would compile them
    scenes = FastScenes(kind=checker)
    jobs = [(r, s, pid, why) for r in robots for s in scenarios for pid, why in listed_problems(mbm, r, s, per, seed)]
    names = [*planners, *([VAMP] if vamp is not None else [])]
    runners: dict[str, Any] = {}
    rows: list[dict[str, Any]] = []
    with progress(len(jobs) * len(names), "mbm planning") as advance:
        for j, (robot, scenario, pid, why) in enumerate(jobs):
            new: list[dict[str, Any]] = []
            if why is not None:
                for name in names:
                    new.append({**_row_base(robot, scenario, pid, name), "status": "INVALID_PROBLEM",
                                "invalid_reason": why})
                    advance()
            else:
                data, base = load_problem(mbm, robot, scenario, pid)
                cache = scenes.cache()  # one checker per problem; every planner runs once on it, so each is cold
                plain = None
                req = None
                for k, name in enumerate(planners):
                    req = PlanRequest.from_json({**data, **planner_fields(name, time_limit, seed * 1000 + k)},
                                                base_dir=base)
                    checker = cache.scene(req).checker  # built on the first planner's request (set-up, not timed)
                    if plain is None:
                        plain = recheck_checker(req)
                    fc0 = _fast_counters(checker)
                    t0, c0 = time.perf_counter(), time.process_time()
                    res = plan(req, cache=cache)
                    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                    stats = dict(res.stats or {})
                    fc1 = _fast_counters(checker)
                    row = _row_base(robot, scenario, pid, name)
                    row.update({
                        "status": res.status, "solved": res.status == "SUCCESS",
                        "time_s": float(stats.get("time_s", wall)), "wall_s": wall, "cpu_s": cpu,
                        "collision_checks": int(stats.get("collision_checks", 0) or 0),
                        "exact_configs": fc1["exact_configs"] - fc0["exact_configs"],
                        "certified_points": fc1["certified"] - fc0["certified"],
                        "path_nodes": int(stats.get("path_nodes", 0) or 0),
                        "path_length": float(stats["path_length"]) if res.status == "SUCCESS" else math.nan,
                    })
                    for stage, v in dict(stats.get("stages_s") or {}).items():  # the planner's own stage clocks
                        row[f"stage_{stage}_s"] = float(v)
                    if res.status == "SUCCESS" and res.path is not None:
                        _recheck(row, plain, np.asarray(res.path, dtype=float), f"{name} on {robot}/{scenario}/{pid}")
                    new.append(row)
                    advance()
                if vamp is not None:
                    if req is None:
                        req = PlanRequest.from_json(data, base_dir=base)
                    if plain is None:
                        plain = recheck_checker(req)
                    if robot not in runners:
                        from servoplan.bench.vamp_peer import VampRunner

                        runners[robot] = VampRunner(vamp, robot)
                    new.append(vamp_row(runners[robot], req, plain, robot, scenario, pid))
                    advance()
            rows += new
            if partial is not None:
                with partial.open("a") as fh:
                    for row in new:
                        fh.write(json.dumps(row, default=float) + "\n")
                if (j + 1) % 25 == 0:
                    write_csv(partial.with_suffix(".csv"), rows)
    return rows


def summarize(rows: list[dict[str, Any]], time_limit: float) -> list[dict[str, Any]]:
    """Per robot x scenario x planner (and per robot x planner over all scenarios, scenario ``all``)."""
    out = []
    keys: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        keys.setdefault((r["robot"], r["scenario"], r["planner"]), []).append(r)
        keys.setdefault((r["robot"], "all", r["planner"]), []).append(r)
    for (robot, scenario, planner), rs in keys.items():
        solved = [r for r in rs if r["solved"]]
        listed = len(rs)
        rs = [r for r in rs if r["status"] != "INVALID_PROBLEM"]  # listed by the index as invalid: not run
        out.append({
            "robot": robot, "scenario": scenario, "planner": planner, "runs": len(rs), "solved": len(solved),
            "listed": listed, "invalid": listed - len(rs),
            "peer_invalid": sum(1 for r in rs if r["status"] in ("INVALID_START", "INVALID_GOAL")),
            "success": len(solved) / len(rs) if rs else math.nan,
            "median_s": median(r["time_s"] for r in solved),
            "p95_s": percentile((r["time_s"] for r in solved), 95),
            "median_plan_s": median(r.get("plan_s", math.nan) for r in solved),
            "median_simplify_s": median(r.get("simplify_s", math.nan) for r in solved),
            "median_s_fail_as_limit": median(r["time_s"] if r["solved"] else time_limit for r in rs),
            "median_checks": median(r["collision_checks"] for r in solved),
            "median_path_length": median(r["path_length"] for r in solved),
            "recheck_failures": sum(1 for r in solved if r["recheck_ok"] is False),
        })
    order = {s: i for i, s in enumerate((*SCENARIOS, "all"))}
    out.sort(key=lambda r: (r["robot"], order.get(r["scenario"], 99), r["planner"]))
    return out


def target_verdicts(summary: list[dict[str, Any]], robots: list[str]) -> list[dict[str, Any]]:
    """The issue's planner targets, per robot (on the problems of this run)."""
    out = []
    by = {(r["robot"], r["scenario"], r["planner"]): r for r in summary}
    lz_all = [by[(rb, "all", "lazyprm")] for rb in robots if (rb, "all", "lazyprm") in by]
    if lz_all:
        solved = sum(r["solved"] for r in lz_all)
        runs = sum(r["runs"] for r in lz_all)
        out.append({"target": "Lazy PRM solves >= 95 % of the problems", "value": f"{solved}/{runs}",
                    "met": runs > 0 and solved >= 0.95 * runs})
    for rb in robots:
        worse = []
        slower = []
        for sc in SCENARIOS:
            a, b = by.get((rb, sc, "lazyprm")), by.get((rb, sc, "rrtconnect"))
            if a is None or b is None:
                continue
            if a["solved"] < b["solved"]:
                worse.append(sc)
        a, b = by.get((rb, "all", "lazyprm")), by.get((rb, "all", "rrtconnect"))
        if a is not None and b is not None:
            if not (a["median_s"] <= b["median_s"]):
                slower.append("all")
            out.append({"target": f"{rb}: Lazy PRM solves >= RRTConnect on every scenario",
                        "value": "worse on " + ", ".join(worse) if worse else "every scenario", "met": not worse})
            out.append({"target": f"{rb}: Lazy PRM median <= RRTConnect median",
                        "value": f"{a['median_s']:.3g} s vs {b['median_s']:.3g} s", "met": not slower})
    return out


def side_by_side(rows: list[dict[str, Any]], ours: str = "lazyprm") -> list[dict[str, Any]]:
    """Per robot x scenario (then per robot, then overall): our planner ``ours`` beside VAMP.

    Solved fractions count every problem valid on the exact checker (``INVALID_PROBLEM`` rows apart, counted as
    ``invalid``); VAMP's ``vamp_invalid`` are those its sphere model rejects at the start or goal (it cannot
    solve them). ``colliding`` = returned paths that collide under the dense exact re-check. ``ratio`` = our
    median time / VAMP's median plan + simplify time.
    """
    groups: list[tuple[str, str, list[dict[str, Any]]]] = []
    robots = sorted({r["robot"] for r in rows}, key=lambda r: ROBOTS.index(r) if r in ROBOTS else 99)
    for rb in robots:
        for sc in SCENARIOS:
            sel = [r for r in rows if r["robot"] == rb and r["scenario"] == sc]
            if sel:
                groups.append((rb, sc, sel))
        groups.append((rb, "all", [r for r in rows if r["robot"] == rb]))
    if len(robots) > 1:
        groups.append(("all", "all", rows))
    out = []
    for rb, sc, sel in groups:
        row: dict[str, Any] = {"robot": rb, "scenario": sc}
        for tag, name in (("ours", ours), ("vamp", VAMP)):
            rs = [r for r in sel if r["planner"] == name]
            runs = [r for r in rs if r["status"] != "INVALID_PROBLEM"]
            solved = [r for r in runs if r["solved"]]
            row[f"{tag}_runs"] = len(runs)
            row[f"{tag}_solved"] = len(solved)
            row[f"{tag}_success"] = len(solved) / len(runs) if runs else math.nan
            row[f"{tag}_median_s"] = median(r["time_s"] for r in solved)
            row[f"{tag}_colliding"] = sum(1 for r in solved if r["recheck_ok"] is False)
            row[f"{tag}_rechecked"] = sum(1 for r in solved if r["recheck_ok"] is not None)
            if tag == "ours":
                row["invalid"] = len(rs) - len(runs)
                row["ours_median_cpu_s"] = median(r.get("cpu_s", math.nan) for r in solved)
            else:
                row["vamp_invalid"] = sum(1 for r in runs if r["status"] in ("INVALID_START", "INVALID_GOAL"))
                row["vamp_median_plan_s"] = median(r.get("plan_s", math.nan) for r in solved)
                row["vamp_median_simplify_s"] = median(r.get("simplify_s", math.nan) for r in solved)
        om, vm = row["ours_median_s"], row["vamp_median_s"]
        row["ratio"] = om / vm if math.isfinite(om) and math.isfinite(vm) and vm > 0 else math.nan
        out.append(row)
    return out


def stage_shares(rows: list[dict[str, Any]], planner: str = "lazyprm") -> list[dict[str, Any]]:
    """Per robot x scenario (and per robot): where ``planner``'s time goes, from its own stage clocks
    (``stage_<name>_s`` columns): each stage's share of the summed ``time_s`` of all its runs, plus the median CPU
    time per query (``cpu_s``: process time, robust to other jobs sharing the cores)."""
    runs = [r for r in rows if r["planner"] == planner and r["status"] != "INVALID_PROBLEM"]
    stages = sorted({k[len("stage_"):-len("_s")] for r in runs for k in r if k.startswith("stage_")})
    if not stages:
        return []
    out = []
    for rb in [rb for rb in ROBOTS if any(r["robot"] == rb for r in runs)]:
        for sc in [*SCENARIOS, "all"]:
            sel = [r for r in runs if r["robot"] == rb and (sc == "all" or r["scenario"] == sc)]
            total = sum(float(r["time_s"]) for r in sel if math.isfinite(float(r["time_s"])))
            if not sel or total <= 0:
                continue
            row: dict[str, Any] = {"robot": rb, "scenario": sc, "runs": len(sel), "total_s": total,
                                   "median_cpu_s": median(r.get("cpu_s", math.nan) for r in sel if r["solved"]),
                                   "median_wall_s": median(r["time_s"] for r in sel if r["solved"])}
            for st in stages:
                v = sum(float(r.get(f"stage_{st}_s", 0.0) or 0.0) for r in sel)
                row[f"{st}_share"] = v / total
            row["other_share"] = max(0.0, 1.0 - sum(row[f"{st}_share"] for st in stages))
            out.append(row)
    return out


#: the issue's MotionBenchMaker targets for our planner (every problem, 10 s each)
MBM_TARGETS = {"solved": 0.995, "median_s": 0.005, "cage_median_s": 0.050, "colliding": 0}


def mbm_targets(rows: list[dict[str, Any]], ours: str = "lazyprm") -> list[dict[str, Any]]:
    """The issue's MBM targets for ``ours`` over the rows' problems (both robots together)."""
    runs = [r for r in rows if r["planner"] == ours and r["status"] != "INVALID_PROBLEM"]
    if not runs:
        return []
    solved = [r for r in runs if r["solved"]]
    med = median(r["time_s"] for r in solved)
    cage = median(r["time_s"] for r in solved if r["scenario"] == "cage")
    colliding = sum(1 for r in solved if r["recheck_ok"] is False)
    out = [{"target": f"{ours}: >= 99.5 % solved", "value": f"{len(solved)}/{len(runs)} "
            f"({100 * len(solved) / len(runs):.1f} %)", "met": len(solved) >= MBM_TARGETS["solved"] * len(runs)},
           {"target": f"{ours}: median <= 5 ms per query, cold", "value": f"{1e3 * med:.3g} ms",
            "met": med <= MBM_TARGETS["median_s"]}]
    if math.isfinite(cage):
        out.append({"target": f"{ours}: cage median <= 50 ms", "value": f"{1e3 * cage:.3g} ms",
                    "met": cage <= MBM_TARGETS["cage_median_s"]})
    out.append({"target": f"{ours}: 0 returned paths colliding under the exact meshes",
                "value": f"{colliding} of {len(solved)}", "met": colliding == 0})
    return out


# ---------------------------------------------------------------------------------------------------------------
# checker micro-benchmark


def micro_configurations(robot: Any, data: dict[str, Any], rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` configurations of one problem: start, goal, 40 % uniform, 45 % near the goal, 15 % near the start."""
    s, g = np.asarray(data["start"], float), np.asarray(data["goal"], float)
    k_u, k_g = int(0.40 * n), int(0.45 * n)
    k_s = max(0, n - 2 - k_u - k_g)
    near_g = g + rng.normal(0, 1, (k_g, robot.nq)) * rng.choice([0.02, 0.08, 0.2], (k_g, 1))
    near_s = s + rng.normal(0, 0.1, (k_s, robot.nq))
    Q = np.vstack([s, g, robot.random_configurations(rng, k_u), near_g, near_s])
    return np.clip(Q, robot.lower, robot.upper)


def _timed(fn: Any, *args: Any) -> tuple[Any, float]:
    """``fn(*args)`` and the process CPU time it took (s): robust to other jobs on shared cores."""
    t0 = time.process_time()
    out = fn(*args)
    return out, time.process_time() - t0


def checker_bench(mbm: Path, robots: list[str], scenarios: list[str], n_configs: int, seed: int,
                  motions_per_scene: int = 12) -> list[dict[str, Any]]:
    """Plain vs default vs fast checker per robot (one problem per scenario; ``n_configs`` per robot)."""
    from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions
    from servoplan.robot.checking.mesh import FastCollisionChecker, FastOptions
    from servoplan.robot.model import load_robot
    from servoplan.robot.scene import Scene

    rows = []
    rng = np.random.default_rng(seed)
    per_scene = max(10, math.ceil(n_configs / len(scenarios)))
    with progress(len(robots) * len(scenarios), "mbm checker") as advance:
        for rb in robots:
            acc: dict[str, float] = {k: 0.0 for k in ("plain", "default", "fast_single", "fast_batch",
                                                       "fast_proxies", "m_plain", "m_fast", "m_skip")}
            manager = ""
            n_total = n_single = dis = dis_single = m_total = m_dis = 0
            exact = proxied = 0
            valid_count = 0
            proxies = None
            t_build = 0.0
            for sc in scenarios:
                pid = problem_ids(mbm, rb, sc, 1, seed)[0]
                data, base = load_problem(mbm, rb, sc, pid)
                robot = load_robot(data["robot"], base)
                scene = Scene.from_json(data["scene"])
                plain = CollisionChecker(robot, scene, CollisionOptions(broad_phase=False))
                default = CollisionChecker(robot, scene)
                tb = time.perf_counter()
                fast = FastCollisionChecker(robot, scene, proxies=proxies)
                t_build += time.perf_counter() - tb
                proxies = fast.proxies
                manager = fast.fast_manager
                skip = FastCollisionChecker(robot, scene, fast=FastOptions(skip_steps=True), proxies=proxies)
                Q = micro_configurations(robot, data, rng, per_scene)
                ref, t = _timed(lambda Q=Q, c=plain: np.array([c.is_valid(q) for q in Q]))
                acc["plain"] += t
                d, t = _timed(lambda Q=Q, c=default: np.array([c.is_valid(q) for q in Q]))
                acc["default"] += t
                f1, t = _timed(lambda Q=Q, c=fast: np.array([c.is_valid(q) for q in Q]))
                acc["fast_single"] += t
                fb, t = _timed(fast.is_valid_batch, Q)
                acc["fast_batch"] += t
                sub = Q[::4]
                fp, t = _timed(skip.is_valid_batch_proxies, sub)
                acc["fast_proxies"] += t * (Q.shape[0] / sub.shape[0])
                exact += skip.fast_counters.exact_configs
                proxied += skip.fast_counters.proxy_configs
                n_total += Q.shape[0]
                n_single += sub.shape[0]
                valid_count += int(ref.sum())
                dis += int((fb != ref).sum()) + int((d != ref).sum()) + int((f1 != ref).sum())
                dis_single += int((fp != ref[::4]).sum())
                # motions: start/goal-anchored segments to valid and random targets, reference grid 0.01 rad
                s, g = np.asarray(data["start"], float), np.asarray(data["goal"], float)
                targets = Q[ref][: motions_per_scene]
                for i, q1 in enumerate(targets):
                    q0 = g if i % 2 else s
                    a, ta = _timed(plain.first_collision, q0, q1, 0.01)
                    b, tf = _timed(fast.first_collision, q0, q1, 0.01)
                    e, tk = _timed(skip.first_collision, q0, q1, 0.01)
                    acc["m_plain"] += ta
                    acc["m_fast"] += tf
                    acc["m_skip"] += tk
                    m_total += 1
                    for m in (b, e):
                        same = a.valid == m.valid and (a.valid or np.allclose(a.first_invalid, m.first_invalid))
                        m_dis += 0 if same else 1
                advance()
            rows.append({
                "robot": rb, "configurations": n_total, "valid_fraction": valid_count / max(1, n_total),
                "plain_us": 1e6 * acc["plain"] / n_total, "default_us": 1e6 * acc["default"] / n_total,
                "fast_single_us": 1e6 * acc["fast_single"] / n_total,
                "fast_batch_us": 1e6 * acc["fast_batch"] / n_total,
                "fast_proxies_us": 1e6 * acc["fast_proxies"] / n_total, "manager": manager,
                "ratio_batch": acc["plain"] / acc["fast_batch"] if acc["fast_batch"] else math.nan,
                "ratio_single": acc["plain"] / acc["fast_single"] if acc["fast_single"] else math.nan,
                "disagreements": dis, "disagreements_single": dis_single, "single_checked": n_single,
                "exact_fraction": exact / max(1, proxied),
                "motions": m_total, "motion_plain_ms": 1e3 * acc["m_plain"] / max(1, m_total),
                "motion_fast_ms": 1e3 * acc["m_fast"] / max(1, m_total),
                "motion_ratio": acc["m_plain"] / acc["m_fast"] if acc["m_fast"] else math.nan,
                "motion_skip_ms": 1e3 * acc["m_skip"] / max(1, m_total),
                "motion_disagreements": m_dis, "proxy_fit_s": t_build,
            })
    return rows


# ---------------------------------------------------------------------------------------------------------------
# outputs


def _plots(out: Path, summary: list[dict[str, Any]], checker: list[dict[str, Any]], robots: list[str],
           planners: list[str]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    if summary:
        for metric, fname, ylabel in (("success", "mbm_success.png", "solved fraction"),
                                      ("median_s", "mbm_time.png", "median time of solved runs (s)")):
            fig, axes = plt.subplots(1, len(robots), figsize=(6.5 * len(robots), 4.2), squeeze=False)
            for ax, rb in zip(axes[0], robots, strict=True):
                scs = [s for s in (*SCENARIOS, "all") if any(r["robot"] == rb and r["scenario"] == s for r in summary)]
                x = np.arange(len(scs))
                wdt = 0.8 / max(1, len(planners))
                for k, pl in enumerate(planners):
                    vals = []
                    for s in scs:
                        r = next((r for r in summary if r["robot"] == rb and r["scenario"] == s and r["planner"] == pl),
                                 None)
                        vals.append(np.nan if r is None else r[metric])
                    ax.bar(x + (k - (len(planners) - 1) / 2) * wdt, vals, wdt, label=pl)
                if metric == "median_s":
                    ax.set_yscale("log")
                    ref = REFERENCE[rb]["median_s"]
                    ax.axhline(ref, color="k", ls="--", lw=0.8, label="issue reference RRTConnect (all)")
                ax.set_xticks(x, scs, rotation=30, ha="right")
                ax.set_ylabel(ylabel)
                ax.set_title(rb)
                if metric == "median_s":
                    ax.legend(fontsize=7)
                else:  # below the bars: the top of the plot is where the solved fractions reach 1
                    ax.set_ylim(0, 1.3)
                    ax.legend(fontsize=7, ncol=len(planners), loc="upper center")
            fig.tight_layout()
            fig.savefig(out / fname, dpi=110)
            plt.close(fig)
            files.append(fname)
    if checker:
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        labels = ["plain", "default", "fast_single", "fast_batch", "fast_proxies"]
        x = np.arange(len(checker))
        for k, lab in enumerate(labels):
            ax.bar(x + (k - 2) * 0.16, [r[f"{lab}_us"] for r in checker], 0.16, label=lab)
        ax.set_xticks(x, [r["robot"] for r in checker])
        ax.set_ylabel("us per configuration")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        ax.set_title("collision check cost on MBM configurations")
        fig.tight_layout()
        fig.savefig(out / "mbm_checker.png", dpi=110)
        plt.close(fig)
        files.append("mbm_checker.png")
    return files


def _vamp_plot(out: Path, side: list[dict[str, Any]], ours: str) -> list[str]:
    """``mbm_vamp.png``: per robot and scenario, ours vs VAMP: solved fraction, median time (log scale) and the
    fraction of returned paths that collide under the exact re-check."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = [rb for rb in ROBOTS if any(r["robot"] == rb for r in side)]
    if not robots:
        return []
    for r in side:
        for tag in ("ours", "vamp"):
            n = r[f"{tag}_rechecked"]
            r[f"{tag}_colliding_fraction"] = r[f"{tag}_colliding"] / n if n else math.nan
    metrics = (("success", "solved fraction"), ("median_s", "median time per solved query (s)"),
               ("colliding_fraction", "returned paths colliding\n(exact meshes, 0.005 rad)"))
    fig, axes = plt.subplots(len(metrics), len(robots), figsize=(6.5 * len(robots), 10), squeeze=False)
    labels = (("ours", f"{ours} (exact meshes)"), ("vamp", "VAMP RRTConnect (spheres)"))
    for col, rb in enumerate(robots):
        sel = [r for r in side if r["robot"] == rb]
        x = np.arange(len(sel))
        for row, (key, ylabel) in enumerate(metrics):
            ax = axes[row][col]
            for k, (tag, label) in enumerate(labels):
                vals = [r[f"{tag}_{key}"] for r in sel]
                bars = ax.bar(x + (k - 0.5) * 0.4, vals, 0.4, label=label)
                if key != "median_s":
                    texts = [f"{r[tag + '_solved']}/{r[tag + '_runs']}" if key == "success" else
                             f"{r[tag + '_colliding']}/{r[tag + '_rechecked']}" for r in sel]
                    ax.bar_label(bars, texts, fontsize=5, rotation=90, padding=2)
            if key == "median_s":
                ax.set_yscale("log")
            elif key == "success":
                lo = min([r[f"{t}_success"] for r in sel for t in ("ours", "vamp")
                          if math.isfinite(r[f"{t}_success"])] or [0.0])
                ax.set_ylim(max(0.0, min(0.9, lo - 0.05)), 1.06)
            else:
                ax.set_ylim(0, 1.1)
            ax.set_xticks(x, [r["scenario"] for r in sel], rotation=30, ha="right")
            ax.set_ylabel(ylabel)
            ax.set_title(rb)
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, names, loc="upper center", ncol=2, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.965))
    fig.savefig(out / "mbm_vamp.png", dpi=110)
    plt.close(fig)
    return ["mbm_vamp.png"]


def _ompl_logs(out: Path, rows: list[dict[str, Any]], robots: list[str], planners: list[str], time_limit: float,
               seed: int, total: float) -> list[str]:
    files = []
    for rb in robots:
        runs = []
        for pl in planners:
            rr = [r for r in rows if r["robot"] == rb and r["planner"] == pl]
            runs.append(PlannerRuns(name=f"geometric_{pl}", runs=[Run(
                planner=pl, status=r["status"], time_s=r["time_s"], wall_s=r["wall_s"],
                collision_checks=r["collision_checks"], path_nodes=r["path_nodes"],
                path_length=r["path_length"], extra={"recheck_ok": r["recheck_ok"]}) for r in rr]))
        if not any(p.runs for p in runs):
            continue
        path = out / f"mbm_{rb}.log"
        write_ompl_log(path, f"mbm_{rb}", runs, time_limit=time_limit, seed=seed,
                       setup=f"MotionBenchMaker {rb}, FastCollisionChecker, motion grid {MOTION_STEP} rad",
                       total_time=total, properties={"robot": ("VARCHAR(32)", rb)})
        files.append(path.name)
    return files


def _read_checker_csv(path: Path) -> list[dict[str, Any]]:
    """Rows of a previous ``mbm_checker.csv`` (numbers parsed)."""
    import csv

    def num(v: str) -> Any:
        try:
            f = float(v)
        except ValueError:
            return v
        return int(f) if f.is_integer() and "." not in v and "e" not in v.lower() else f

    with path.open() as fh:
        return [{k: num(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _find(summary: list[dict[str, Any]], robot: str, scenario: str, planner: str) -> dict[str, Any] | None:
    return next((r for r in summary if r["robot"] == robot and r["scenario"] == scenario and r["planner"] == planner),
                None)


def summary_table(summary: list[dict[str, Any]]) -> str:
    """The document's table: per robot and planner, problems solved over all scenarios (the ``all`` rows), the
    median of the scenarios' median times, and the re-check failures."""
    body = []
    summary = [r for r in summary if r["scenario"] != "all"]
    for robot in sorted({r["robot"] for r in summary}):
        for planner in sorted({r["planner"] for r in summary if r["robot"] == robot}):
            sel = [r for r in summary if r["robot"] == robot and r["planner"] == planner]
            runs = sum(int(r["runs"]) for r in sel)
            solved = sum(int(r["solved"]) for r in sel)
            meds = [float(r["median_s"]) for r in sel if r["median_s"] not in ("", None)]
            med = f"{statistics.median(meds):.3g}" if meds else "-"
            body.append([robot, planner, f"{solved} / {runs}", med,
                         sum(int(r["recheck_failures"]) for r in sel)])
    return markdown_table(["robot", "planner", "solved", "median of scenario medians (s)", "re-check failures"],
                          body)


VAMP_NOTES = """\
VAMP 0.6.4 (Kavraki Lab, Apache-2.0; `bench/vamp_peer.py`, imported only with `--peer vamp`) runs its
RRTConnect with its own defaults (`vamp.configure_robot_and_planner_with_kwargs(robot, "rrtc")`: its RRT range,
its iteration budget instead of a time limit, Halton sampler reset per problem), then its `simplify`, in the same
process on the same problems. Its times are its own nanosecond counters (plan, simplify); ours are the plan
API's `time_s` (planning + smoothing; the checker is built before the clock starts, as VAMP's environment is),
each run cold (a new roadmap cache per problem). Obstacles go to VAMP as its MBM loader passes them: boxes as
cuboids, spheres as spheres, cylinders as capsules (in `box`, as the cuboid around the cylinder), moved into
VAMP's world frame (the UR5's `offset_link`: 0.9144 m up, 1.57 rad about z). The UR5 `pedestal` (MBM's stand,
absent from VAMP's problems) is left out for VAMP: with it, VAMP's base spheres put every UR5 start in
collision. Every path VAMP returns (after `simplify`) is then re-checked like ours: servoplan's exact mesh checker
(`CollisionChecker()`, every pair its broad phase leaves, pedestal included) on every segment at 0.005 rad. VAMP's
*invalid* are problems whose start or goal its sphere model rejects."""


def _fmt_ms(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{1e3 * v:.3g}"


def _vamp_markdown(side: list[dict[str, Any]], note: str, ours: str) -> list[str]:
    lines = ["## VAMP side by side", ""]
    if note:
        return [*lines, note, ""]
    lines += [VAMP_NOTES, ""]
    body = []
    for r in side:
        body.append([r["robot"], r["scenario"],
                     f"{r['ours_solved']}/{r['ours_runs']}" + (f" ({r['invalid']} invalid)" if r["invalid"] else ""),
                     _fmt_ms(r["ours_median_s"]), _fmt_ms(r["ours_median_cpu_s"]),
                     f"{r['ours_colliding']}/{r['ours_rechecked']}",
                     f"{r['vamp_solved']}/{r['vamp_runs']}", r["vamp_invalid"], _fmt_ms(r["vamp_median_plan_s"]),
                     _fmt_ms(r["vamp_median_simplify_s"]), _fmt_ms(r["vamp_median_s"]),
                     f"{r['vamp_colliding']}/{r['vamp_rechecked']}",
                     "-" if not math.isfinite(r["ratio"]) else f"{r['ratio']:.3g}"])
    lines.append(markdown_table(
        ["robot", "scenario", f"{ours} solved", f"{ours} median ms", f"{ours} median CPU ms", f"{ours} colliding",
         "VAMP solved",
         "VAMP invalid", "VAMP plan ms", "VAMP simplify ms", "VAMP plan+simplify ms", "VAMP colliding",
         "time ratio ours/VAMP"], body))
    lines.append("")
    return lines


def this_command(args: argparse.Namespace, planners: list[str]) -> str:
    """The ``servoplan bench mbm`` command line of this run (the options that change the tables)."""
    parts = ["servoplan bench mbm", f"--per-scenario {args.per_scenario}", f"--time {args.time:g}"]
    if planners != list(PLANNERS):
        parts.append(f"--planners {','.join(planners)}")
    if args.robot != "all":
        parts.append(f"--robot {args.robot}")
    if args.scenario != "all":
        parts.append(f"--scenario {args.scenario}")
    if getattr(args, "checker", "default") != "default":
        parts.append(f"--checker {args.checker}")
    if getattr(args, "peer", "none") != "none":
        parts.append(f"--peer {args.peer}")
    if args.no_checker:
        parts.append("--no-checker")
    if args.seed != 1:
        parts.append(f"--seed {args.seed}")
    return " ".join(parts)


def _stages_markdown(shares: list[dict[str, Any]], planner: str) -> list[str]:
    if not shares:
        return []
    stages = [k[: -len("_share")] for k in shares[0] if k.endswith("_share")]
    lines = [f"### Where {planner}'s time goes", "",
             f"Each stage's share of the summed planning time of every {planner} run (the planner's own stage "
             "clocks: *collision* = checking the candidate paths' edges, then shortening and certifying the found "
             "path at the certification step, *search* = the shortest-path searches, *roadmap* = sampling and the "
             "k-NN graph, *enhancement* = growing the roadmap where the search found nothing, *other* = the rest "
             "of the API's time: set-up, smoothing). Median "
             "wall and CPU time per solved query beside (CPU = process time: the cores were shared, so wall "
             "times include waiting for them).", ""]
    lines.append(markdown_table(
        ["robot", "scenario", "runs", "median wall ms", "median CPU ms", *[f"{st} %" for st in stages]],
        [[r["robot"], r["scenario"], r["runs"], _fmt_ms(r["median_wall_s"]), _fmt_ms(r["median_cpu_s"]),
          *[f"{100 * r[f'{st}_share']:.0f}" for st in stages]] for r in shares]))
    lines.append("")
    return lines


def _markdown(summary: list[dict[str, Any]], checker: list[dict[str, Any]], verdicts: list[dict[str, Any]],
              args: argparse.Namespace, robots: list[str], planners: list[str], elapsed: float,
              rechecked: int, recheck_fail: int, peer: list[str] | None = None) -> str:
    lines = ["# MotionBenchMaker (UR5, Panda)", "",
             "Generated by `servoplan bench mbm` (`bench/mbm.py`). Machine: 2 shared cores, Python 3.11, "
             "OMPL 2.0.1 wheels, Pinocchio 4.1 + coal 3.0.3; timings were taken while other jobs shared the "
             "cores, so absolute times are noisy — ratios are measured in the same process.", ""]
    if checker:
        lines += ["## Exact checker: plain mesh checker vs FastCollisionChecker", "",
                  "Configurations from one MBM problem per scenario (starts, goals, 40 % uniform, 45 % near the "
                  "goal, 15 % near the start). *plain* = `CollisionChecker(broad_phase=False)` (all pairs: the "
                  "reference and the baseline), *default* = `CollisionChecker()` (its SSaP broad phase), *fast* = "
                  "`FastCollisionChecker.is_valid` (hull proofs + exact stages), "
                  "*fast batch* = "
                  "`is_valid_batch`, *proxies* = `is_valid_batch_proxies` (NumPy sphere proxies + exact pairs "
                  "where they touch). Times are process CPU time (`time.process_time`, robust to the other jobs on "
                  "the shared cores). *disagree* counts verdicts of default, fast, fast batch and proxies that "
                  "differ from plain. Motions: `first_collision` at 0.01 rad from the start or goal to sampled "
                  "free configurations, plain vs fast (walk) vs fast with certified step skipping "
                  "(`skip_steps=True`); *motion disagree* = different validity or first colliding grid point.", ""]
        lines.append(markdown_table(
            ["robot", "configs", "valid", "pipeline", "plain us", "default us", "fast us", "fast batch us",
             "proxies us", "plain/fast", "disagree", "motion plain ms", "motion fast ms", "motion skip ms",
             "plain/fast motion", "motion disagree"],
            [[r["robot"], r["configurations"], r["valid_fraction"], r["manager"], r["plain_us"], r["default_us"],
              r["fast_single_us"], r["fast_batch_us"], r["fast_proxies_us"], r["ratio_single"],
              r["disagreements"] + r["disagreements_single"], r["motion_plain_ms"], r["motion_fast_ms"],
              r["motion_skip_ms"], r["motion_ratio"], r["motion_disagreements"]] for r in checker]))
        lines.append("")
    if summary:
        from servoplan.planners.lazy_prm import LazyPRMOptions

        lines += ["## Planners on MBM problems", "",
                  f"{args.per_scenario} problem(s) per robot and scenario (seeded sample of the default set, seed "
                  f"{args.seed}), {args.time:g} s per run, planners {', '.join(planners)} through "
                  f"`servoplan.planners.api.plan` on the same {CHECKER_LABEL[getattr(args, 'checker', 'mesh')]} "
                  f"(motion grid {MOTION_STEP} "
                  "rad), API smoothing on. The Lazy PRM runs with its default options (`LazyPRMOptions()`: its paths "
                  f"certified at `certify_step` = {LazyPRMOptions().certify_step} rad). "
                  "Time = the API's `time_s` (planning + smoothing); medians and p95 "
                  "over solved runs; path length (rad, L2 in joint space) after smoothing. "
                  f"Every returned path was re-checked with the exact mesh checker (`CollisionChecker()`) at "
                  f"{MOTION_STEP} rad: "
                  f"{rechecked} paths of ours re-checked, {recheck_fail} collided"
                  f"{' (VAMP: see below)' if peer else ''}.", ""]
        lines.append(markdown_table(
            ["robot", "scenario", "planner", "solved", "median s", "p95 s", "median checks", "path length",
             "re-check fails"],
            [[r["robot"], r["scenario"], r["planner"], f"{r['solved']}/{r['runs']}", r["median_s"], r["p95_s"],
              r["median_checks"], r["median_path_length"], r["recheck_failures"]] for r in summary]))
        lines.append("")
        lines += ["### Beside the reference figures", ""]
        ref_rows = []
        for rb in robots:
            rr = _find(summary, rb, "all", "rrtconnect")
            lz = _find(summary, rb, "all", "lazyprm")
            ref = REFERENCE[rb]
            ref_rows.append([rb, "issue reference: OMPL RRTConnect + plain Python mesh checker (10/scenario, 10 s)",
                             f"{ref['solved']}/{ref['runs']}", ref["median_s"]])
            used = "the default checker" if getattr(args, "checker", "default") == "default" \
                else "FastCollisionChecker"
            if rr is not None:
                ref_rows.append([rb, f"this run: OMPL RRTConnect + {used}", f"{rr['solved']}/{rr['runs']}",
                                 rr["median_s"]])
            if lz is not None:
                ref_rows.append([rb, f"this run: our Lazy PRM + {used}", f"{lz['solved']}/{lz['runs']}",
                                 lz["median_s"]])
            ref_rows.append([rb, "VAMP published RRTConnect median (theirs, SIMD spheres, Ryzen 9 7950X)",
                             "608/700" if rb == "ur5" else "699/700", VAMP_MEDIAN_S[rb]])
        lines.append(markdown_table(["robot", "what", "solved", "median s"], ref_rows))
        lines.append("")
    lines += peer or []
    if checker:
        for r in checker:
            verdicts = [*verdicts,
                        {"target": f"{r['robot']}: fast checker >= 5x faster per configuration than plain",
                         "value": f"{r['ratio_single']:.2f}x single, {r['ratio_batch']:.2f}x batch",
                         "met": r["ratio_single"] >= 5 or r["ratio_batch"] >= 5},
                        {"target": f"{r['robot']}: zero disagreements with the plain checker",
                         "value": f"{int(r['disagreements']) + int(r['disagreements_single'])} on "
                                  f"{int(r['configurations'])} configurations, {int(r['motion_disagreements'])} "
                                  f"on {int(r['motions'])} motions",
                         "met": int(r["disagreements"]) + int(r["disagreements_single"]) + int(
                             r["motion_disagreements"]) == 0}]
    if verdicts:
        lines += ["### Targets (on this run's problems)", ""]
        lines.append(markdown_table(["target", "value", "met"], [[v["target"], v["value"], "yes" if v["met"] else
                                                                   "NO"] for v in verdicts]))
        lines.append("")
    if checker:  # the staged mesh checker's table is in the report: how it stays exact
        lines += ["## How the fast checker stays exact", "", NOTES, ""]
    else:
        lines += ["## The checker", "", DEFAULT_CHECKER_NOTE, ""]
    lines += ["## Reproduce", "",
              "```",
              f"nice -n 10 {this_command(args, planners)}   # this table",
              "nice -n 10 servoplan bench mbm --checker-only                                # checker table",
              "nice -n 10 servoplan bench mbm --per-scenario 100 --time 10                  # the full 1 400 problems",
              "```", "",
              "The full run is 1 400 problems x 4 planners x up to 10 s (several hours on 2 shared cores).",
              "", f"Elapsed: {elapsed:.0f} s." if not args.from_runs else
              f"Tables rebuilt from `{Path(args.from_runs).name}` (the planning run's rows).", ""]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the bench; print a JSON summary on stdout."""
    from servoplan.cli import emit_json
    from servoplan.planners import registry

    mbm = Path(args.mbm_dir) if args.mbm_dir else default_mbm_dir()
    if not (mbm / "index.json").is_file():
        raise InvalidRequest(f"no MBM data at {mbm} (set --mbm-dir or SERVOPLAN_MBM)", field="mbm_dir")
    robots = list(ROBOTS) if args.robot == "all" else [args.robot]
    if args.scenario != "all" and args.scenario not in SCENARIOS:
        raise InvalidRequest(f"must be one of {', '.join(SCENARIOS)} or all", field="scenario")
    scenarios = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    if not 1 <= args.per_scenario <= 100:
        raise InvalidRequest("must be in [1, 100]", field="per_scenario")
    if not (math.isfinite(args.time) and 0 < args.time <= 3600):
        raise InvalidRequest("must be in (0, 3600]", field="time")
    planners = [p.strip().lower() for p in args.planners.split(",") if p.strip()]
    for p in planners:
        registry.info(p)  # InvalidRequest(field="planner") for unknown names
    vamp_mod, vamp_note = None, ""
    if args.peer == "vamp":
        from servoplan.bench.vamp_peer import load_vamp

        vamp_mod, vamp_note = load_vamp()
        if vamp_mod is None and not args.from_runs:
            sys.stderr.write(vamp_note + "\n")
    n_configs = args.configs
    if args.quick:
        args.per_scenario, args.time = 1, min(args.time, 3.0)
        planners = [p for p in planners if p in ("lazyprm", "rrtconnect")] or planners[:2]
        n_configs = min(n_configs, 700)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    checker = [] if (args.no_checker or args.from_runs) else checker_bench(mbm, robots, scenarios, n_configs,
                                                                            args.seed)
    if args.from_runs and not args.no_checker and (out / "mbm_checker.csv").is_file():
        checker = _read_checker_csv(out / "mbm_checker.csv")
    elif checker:
        write_csv(out / "mbm_checker.csv", checker)
    rows: list[dict[str, Any]] = []
    summary: list[dict[str, Any]] = []
    verdicts: list[dict[str, Any]] = []
    files = ["mbm_checker.csv"] if checker else []
    if args.from_runs:
        rows = [json.loads(line) for line in Path(args.from_runs).read_text().splitlines() if line.strip()]
        keep = [*planners, *([VAMP] if args.peer == "vamp" else [])]
        rows = [r for r in rows if r["robot"] in robots and r["scenario"] in scenarios and r["planner"] in keep]
        if args.peer == "vamp":
            vamp_note = "" if any(r["planner"] == VAMP for r in rows) else (
                f"VAMP skipped: the runs file {Path(args.from_runs).name} has no VAMP rows.")
    elif not args.checker_only:
        partial = out / "mbm_runs.jsonl"
        partial.write_text("")
        rows = run_planners(mbm, robots, scenarios, args.per_scenario, args.time, planners, args.seed, partial,
                            vamp=vamp_mod, checker=args.checker)
    if rows:
        summary = summarize(rows, args.time)
        verdicts = target_verdicts(summary, robots) + mbm_targets(rows)
        write_csv(out / "mbm_runs.csv", rows)
        write_csv(out / "mbm_summary.csv", summary)
        files += ["mbm_runs.csv", "mbm_summary.csv"]
        files += _ompl_logs(out, rows, robots, planners, args.time, args.seed, time.perf_counter() - t0)
    files += _plots(out, summary, checker, robots, planners)
    ours = "lazyprm" if "lazyprm" in planners else (planners[0] if planners else "lazyprm")
    side: list[dict[str, Any]] = []
    peer_md: list[str] = []
    if args.peer == "vamp" and rows:
        side = side_by_side(rows, ours) if not vamp_note else []
        if side:
            write_csv(out / "mbm_vamp.csv", side)
            files += ["mbm_vamp.csv", *_vamp_plot(out, side, ours)]
        peer_md = _vamp_markdown(side, vamp_note, ours)
    elif args.peer == "vamp":
        peer_md = _vamp_markdown([], vamp_note, ours)
    shares = stage_shares(rows, ours)
    if shares:
        write_csv(out / "mbm_stages.csv", shares)
        files.append("mbm_stages.csv")
        peer_md += _stages_markdown(shares, ours)
    solved = [r for r in rows if r["solved"] and r["planner"] != VAMP]
    rechecked = sum(1 for r in solved if r["recheck_ok"] is not None)
    recheck_fail = sum(1 for r in solved if r["recheck_ok"] is False)
    md = _markdown(summary, checker, verdicts, args, robots, planners, time.perf_counter() - t0, rechecked,
                   recheck_fail, peer_md)
    write_report(out, "mbm", md, summary=summary_table(summary) if summary else None)
    files.append("mbm.md")
    emit_json({
        "bench": "mbm", "robots": robots, "scenarios": scenarios, "planners": planners,
        "per_scenario": args.per_scenario, "time_limit_s": args.time,
        "checker": checker, "summary": [r for r in summary if r["scenario"] == "all"], "targets": verdicts,
        "paths_rechecked": rechecked, "recheck_failures": recheck_fail,
        "peer": None if args.peer == "none" else {
            "name": args.peer, "ran": not vamp_note, "note": vamp_note,
            "side_by_side": [r for r in side if r["scenario"] == "all"]},
        "files": [str(out / f) for f in files], "elapsed_s": time.perf_counter() - t0,
    })
    return 0 if recheck_fail == 0 else 1
