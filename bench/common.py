"""Shared machinery of the planner benchmarks: problem sets, timing, OMPL benchmark logs, plots, tables.

Everything here is deterministic given a seed: problem sets are generated on the fly from a
``numpy.random.Generator`` (nothing is read from disk), and every plan call carries its own ``seed``.

OMPL log format
    ``write_ompl_log`` emits the text format of ``ompl::tools::Benchmark::saveResultsToStream`` (version line,
    experiment header, ``<<<| ... |>>>`` setup block, the ``status`` enum, then per planner its common
    properties, the per-run property names with their SQL types and one ``; ``-separated line per run).
    ``ompl_benchmark_statistics LOG -d out.db`` turns it into the SQLite database Planner Arena reads.
    (``ompl.tools.Benchmark`` itself crashed in the Python wheel, so we write the format ourselves.)
"""

from __future__ import annotations

import csv
import datetime as _dt
import logging
import math
import platform
import socket
import statistics
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.scene import Floor, Obstacle, Pose, Scene, paper_workspace

log = logging.getLogger(__name__)

# ----------------------------------------------------------------------------------------------------------------
# statistics


def median(values: Iterable[float]) -> float:
    """Median of the finite values, ``nan`` if there are none."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return float(statistics.median(v)) if v else math.nan


def percentile(values: Iterable[float], q: float) -> float:
    """The ``q``-th percentile (0..100, linear interpolation) of the finite values, ``nan`` if none."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return float(np.percentile(v, q)) if v else math.nan


def mean(values: Iterable[float]) -> float:
    """Mean of the finite values, ``nan`` if none."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return float(sum(v) / len(v)) if v else math.nan


def std(values: Iterable[float]) -> float:
    """Sample standard deviation of the finite values (0 for one value, ``nan`` for none)."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return math.nan
    return float(statistics.stdev(v)) if len(v) > 1 else 0.0


def ratio(a: float, b: float) -> float:
    """``a / b``, ``nan`` when either is not finite or ``b`` is 0."""
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return math.nan
    return float(a / b)


def machine_speed() -> float:
    """Seconds for a fixed pure-Python loop (3 million additions; best of 3): how fast the interpreter ran when a
    bench did, so that absolute times of benches run on different days can be put side by side (ratios measured
    in one process need no such correction)."""
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        total = 0
        for i in range(3_000_000):
            total += i
        best = min(best, time.perf_counter() - t0)
    return round(best, 3)


def stage_names(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The planner stages named by the rows' ``stage_<name>_s`` columns, in order of first appearance."""
    names: dict[str, None] = {}
    for r in rows:
        for key in r:
            if key.startswith("stage_"):
                names.setdefault(key[len("stage_"):-len("_s")], None)
    return list(names)


# ----------------------------------------------------------------------------------------------------------------
# timing harness


@dataclass
class Run:
    """One planner call as the benchmarks record it.

    ``time_s`` is the planner's own ``stats.time_s`` (roadmap construction included for a cold Lazy PRM),
    ``wall_s`` the wall-clock time around ``plan()`` (request parsing, robot and checker set-up included).
    """

    planner: str
    status: str
    time_s: float
    wall_s: float
    collision_checks: int
    path_nodes: int
    path_length: float
    stages_s: dict[str, float] = field(default_factory=dict)
    path: list[list[float]] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def solved(self) -> bool:
        """Whether the planner returned ``SUCCESS``."""
        return self.status == "SUCCESS"


def run_plan(data: dict[str, Any], cache: Any = None, label: str | None = None) -> Run:
    """Plan one problem through ``servoplan.planners.api.plan`` and record it as a ``Run``.

    Parameters
    ----------
    data
        The contract's problem JSON (``robot``, ``scene``, ``start``, ``goal``, ``planner``, ...).
    cache
        A ``RoadmapCache`` for warm-roadmap queries, or ``None`` for a cold run.
    label
        The name this configuration is reported under (default: ``data["planner"]``).
    """
    from servoplan.planners.api import plan
    from servoplan.planners.problem import PlanRequest

    t0 = time.perf_counter()
    request = PlanRequest.from_json(data)
    result = plan(request, cache=cache)
    wall = time.perf_counter() - t0
    return run_from_result(result.to_json(), label or str(data.get("planner", "lazyprm")), wall)


def run_from_result(result: dict[str, Any], label: str, wall_s: float) -> Run:
    """A plan result as JSON (``PlanResult.to_json``: what ``plan()`` and a ``plan`` job answer) as a ``Run``."""
    stats = dict(result.get("stats") or {})
    path_list = [[float(x) for x in q] for q in result.get("path") or []] or None
    length = stats.get("path_length")
    return Run(
        planner=label,
        status=str(result.get("status")),
        time_s=float(stats.get("time_s", wall_s)),
        wall_s=wall_s,
        collision_checks=int(stats.get("collision_checks", 0) or 0),
        path_nodes=int(stats.get("path_nodes", 0) or (len(path_list) if path_list else 0)),
        path_length=math.nan if length is None else float(length),
        stages_s={str(k): float(v) for k, v in dict(stats.get("stages_s", {}) or {}).items()},
        path=path_list,
        extra={k: v for k, v in stats.items() if k not in {"time_s", "collision_checks", "path_nodes",
                                                               "path_length", "stages_s", "planner"}},
    )


def quiet_ompl() -> None:
    """Silence OMPL's per-solve ``Info:`` lines on stderr (warnings and errors still show)."""
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_WARN)


@contextmanager
def progress(total: int, description: str) -> Iterator[Callable[[int], None]]:
    """A rich progress bar on stderr; yields ``advance(n=1)``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=False,
        disable=not console.is_terminal,
    ) as bar:
        task = bar.add_task(description, total=total)

        def advance(n: int = 1) -> None:
            bar.advance(task, n)

        yield advance


# ----------------------------------------------------------------------------------------------------------------
# problems


@dataclass(frozen=True)
class BenchProblem:
    """A seeded planning problem: robot, scene, start, goal, and a second goal for warm-roadmap queries.

    ``start``/``goal``/``alt_goal`` are valid configurations (collision-free, within limits); the
    straight joint-space motion from ``start`` to ``goal`` collides (so the problem needs a planner).
    """

    name: str
    robot: str
    family: str
    scene: Scene
    start: tuple[float, ...]
    goal: tuple[float, ...]
    alt_goal: tuple[float, ...] | None = None
    bounds: tuple[tuple[float, float], ...] | None = None

    def request(
        self,
        planner: str = "lazyprm",
        time_limit: float = 5.0,
        seed: int = 0,
        goal: Sequence[float] | None = None,
        options: dict[str, Any] | None = None,
        simplify: bool = True,
    ) -> dict[str, Any]:
        """The contract's problem JSON for this problem (``goal`` overrides the problem's goal).

        ``options`` go to ``planner_options``; ``simplify=False`` asks for the planner's raw path (no shortcutting).
        """
        data: dict[str, Any] = {
            "robot": self.robot,
            "scene": self.scene.to_json(),
            "start": [float(x) for x in self.start],
            "goal": [float(x) for x in (self.goal if goal is None else goal)],
            "planner": planner,
            "allowed_planning_time": float(time_limit),
            "seed": int(seed),
        }
        if self.bounds is not None:
            data["bounds"] = [[float(a), float(b)] for a, b in self.bounds]
        if options:
            data["planner_options"] = dict(options)
        if not simplify:
            data["simplify"] = False
        return data


def lazy_options(**options: Any) -> dict[str, Any]:
    """Lazy PRM options for a problem file's ``planner_options`` (``LazyPRMOptions`` field names)."""
    return {k: v for k, v in options.items() if v is not None}


#: arm reach (m) used to scale generated scenes: HP20D S axis to wrist 1.717 m; UR5 ~0.85 m
REACH = {"hp20d": 1.70, "ur5": 0.85}
#: height (m) of the shoulder above the floor, the vertical centre of generated clutter
SHOULDER = {"hp20d": 0.505, "ur5": 0.089}
FAMILIES = ("easy", "narrow", "cluttered")
#: where starts and goals are drawn (intersected with the joint limits). The UR5's +-2 pi joints would otherwise
#: put start and goal in different windings of the shoulder, which the floor separates (unsolvable pairs):
#: its shoulder lift stays in [-pi, 0] (upper arm above the horizontal) and every other joint in [-pi, pi].
SAMPLE_BOX = {
    "ur5": ((-math.pi, -math.pi, -math.pi, -math.pi, -math.pi, -math.pi), (math.pi, 0.0, math.pi, math.pi, math.pi,
                                                                             math.pi)),
}


def _box(name: str, centre: Sequence[float], size: Sequence[float], yaw: float = 0.0) -> Obstacle:
    return Obstacle(
        name=name,
        shape="box",
        size=[float(s) for s in size],
        pose=Pose(xyz=[float(c) for c in centre], rpy=[0.0, 0.0, float(yaw)]),
    )


def _polar(r: float, az: float, z: float) -> list[float]:
    return [r * math.cos(az), r * math.sin(az), z]


def random_arm_scene(robot: str, family: str, rng: np.random.Generator) -> tuple[Scene, dict[str, Any]]:
    """A scene of boxes around an arm for one problem family, and hints for placing start and goal.

    Families (all scaled by the arm's reach R, boxes kept ≥ 0.3 R away from the base axis):

    ``easy``
        2-4 medium boxes (0.15-0.35 R) scattered in the reachable annulus.
    ``narrow``
        a radial divider wall from 0.3 R to 1.3 R, up to 1.25 R above the shoulder, with one window
        (0.22-0.3 R square) in it; start and goal lie on opposite sides (base-joint azimuth), so the arm
        must thread the window, reach over the wall or swing around its ends.
    ``cluttered``
        10-16 small boxes (0.08-0.2 R) filling the annulus from the floor to above the shoulder.

    Returns
    -------
    scene, hints
        ``hints["azimuth"]``: (start_range, goal_range) for the base joint (rad) or ``None``.
    """
    if robot not in REACH:
        raise InvalidRequest(f"no scene generator for robot '{robot}'", field="robot")
    if family not in FAMILIES:
        raise InvalidRequest(f"unknown family '{family}' (known: {', '.join(FAMILIES)})", field="family")
    R, zs = REACH[robot], SHOULDER[robot]
    obstacles: list[Obstacle] = []
    hints: dict[str, Any] = {"azimuth": None}
    if family == "easy":
        for i in range(int(rng.integers(2, 5))):
            size = rng.uniform(0.15, 0.35, size=3) * R
            r = rng.uniform(0.55, 0.95) * R
            az = rng.uniform(-math.pi, math.pi)
            z = max(size[2] / 2, zs + rng.uniform(-0.3, 0.6) * R)
            obstacles.append(_box(f"box_{i}", _polar(r, az, z), size, yaw=rng.uniform(-math.pi, math.pi)))
    elif family == "narrow":
        az = rng.uniform(-math.pi, math.pi)
        t = 0.06 * R  # wall thickness
        r0, r1 = 0.30 * R, 1.30 * R
        top = zs + 1.25 * R
        win = rng.uniform(0.22, 0.30) * R
        wr = rng.uniform(0.55, 0.8) * R  # window centre radius along the wall
        wz = zs + rng.uniform(0.0, 0.45) * R  # window centre height
        # the wall is a set of boxes in its own frame (u along the wall, z up), rotated by az
        pieces = [
            (r0, wr - win / 2, 0.0, top),  # inner slab, full height
            (wr + win / 2, r1, 0.0, top),  # outer slab, full height
            (wr - win / 2, wr + win / 2, 0.0, wz - win / 2),  # under the window
            (wr - win / 2, wr + win / 2, wz + win / 2, top),  # above the window
        ]
        for i, (u0, u1, z0, z1) in enumerate(pieces):
            if u1 - u0 <= 1e-3 or z1 - z0 <= 1e-3:
                continue
            uc, zc = (u0 + u1) / 2, (z0 + z1) / 2
            obstacles.append(_box(f"wall_{i}", _polar(uc, az, zc), [u1 - u0, t, z1 - z0], yaw=az))
        side = 0.45
        hints["azimuth"] = ((az + side, az + math.pi - side), (az - math.pi + side, az - side))
    else:  # cluttered
        for i in range(int(rng.integers(10, 17))):
            size = rng.uniform(0.08, 0.20, size=3) * R
            r = rng.uniform(0.35, 1.0) * R
            az = rng.uniform(-math.pi, math.pi)
            z = max(size[2] / 2, zs + rng.uniform(-0.5, 0.8) * R)
            obstacles.append(_box(f"clutter_{i}", _polar(r, az, z), size, yaw=rng.uniform(-math.pi, math.pi)))
    # keep every box clear of the base axis
    kept = [ob for ob in obstacles if math.hypot(*ob.pose.xyz[:2]) - 0.5 * max(ob.size[:2]) >= 0.25 * R
            or ob.name.startswith("wall")]
    return Scene(obstacles=kept, floor=Floor(z=0.0)), hints


#: generated starts and goals must stay valid under ``ROBUST_PROBES`` random joint perturbations of up to
#: ``ROBUST_RADIUS`` rad (max-norm): keeps them out of tight pockets of the free space
ROBUST_PROBES, ROBUST_RADIUS = 8, 0.08


def _sample_valid(checker: Any, rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray,
                  az_range: tuple[float, float] | None, tries: int = 2000) -> np.ndarray | None:
    for _ in range(tries):
        q = rng.uniform(lower, upper)
        if az_range is not None:
            a = rng.uniform(*az_range)
            a = (a + math.pi) % (2 * math.pi) - math.pi  # wrap into [-pi, pi)
            # honour the limits of the base joint (both arms allow at least +-pi)
            q[0] = float(np.clip(a, lower[0], upper[0]))
        if checker.is_valid(q):
            probes = q + rng.uniform(-ROBUST_RADIUS, ROBUST_RADIUS, size=(ROBUST_PROBES, q.size))
            if bool(np.all(checker.is_valid_batch(np.clip(probes, lower, upper)))):
                return q
    return None


def arm_problem(robot: str, family: str, seed: int, index: int = 0) -> BenchProblem:
    """One seeded arm problem of a family (``paper`` = the paper workspace with a random start/goal pair).

    The same ``(robot, family, seed)`` always gives the same problem. The start/goal pair is redrawn
    until both are valid and the straight joint-space motion between them collides (at 0.01 rad).
    """
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.model import load_robot

    model = load_robot(robot)
    rng = np.random.default_rng([seed, FAMILIES.index(family) if family in FAMILIES else 7,
                                 list(REACH).index(robot)])
    lower, upper = np.asarray(model.lower, float), np.asarray(model.upper, float)
    if robot in SAMPLE_BOX:
        lower = np.maximum(lower, SAMPLE_BOX[robot][0])
        upper = np.minimum(upper, SAMPLE_BOX[robot][1])
    for _attempt in range(50):
        if family == "paper":
            scene, hints = paper_workspace(), {"azimuth": None}
        else:
            scene, hints = random_arm_scene(robot, family, rng)
        checker = CollisionChecker(model, scene)
        az = hints["azimuth"]
        if az is not None and rng.random() < 0.5:
            az = (az[1], az[0])
        for _pair in range(30):
            start = _sample_valid(checker, rng, lower, upper, None if az is None else az[0])
            goal = _sample_valid(checker, rng, lower, upper, None if az is None else az[1])
            if start is None or goal is None:
                break
            if checker.check_motion(start, goal, 0.01):
                continue  # trivial: the straight segment is free
            alt = _sample_valid(checker, rng, lower, upper, None if az is None else az[1])
            if alt is None:
                break
            return BenchProblem(
                name=f"{robot}_{family}_{index:03d}",
                robot=robot,
                family=family,
                scene=scene,
                start=tuple(float(x) for x in start),
                goal=tuple(float(x) for x in goal),
                alt_goal=tuple(float(x) for x in alt),
            )
    raise RuntimeError(f"could not generate a {family} problem for {robot} from seed {seed}")


def arm_problem_set(robot: str, per_family: int, seed: int = 0,
                    families: Sequence[str] = FAMILIES) -> list[BenchProblem]:
    """``per_family`` problems of each family for one arm, reproducible from ``seed``."""
    problems = []
    for fam in families:
        for i in range(per_family):
            problems.append(arm_problem(robot, fam, seed=seed * 100_003 + i, index=i))
    return problems


def paper6d_problem(seed: int = 0, view_height: float = 0.40) -> BenchProblem:
    """The paper's 6-D query (Figs. 7-8): HP20D in ``paper_workspace()``, from beside a cube stack to the view pose.

    The goal puts the camera ``view_height`` m straight above the target box's top face (IK, collision-free);
    the start is the first seeded valid configuration whose tool is beside the taller cube stack
    (y < -0.6 m, z < 1.1 m) and whose straight motion to the goal collides. Deterministic in ``seed``.
    """
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.kinematics import fk, ik, view_pose
    from servoplan.robot.model import load_robot

    robot = load_robot("hp20d")
    scene = paper_workspace()
    checker = CollisionChecker(robot, scene)
    rng = np.random.default_rng([seed, 6])
    if scene.target is None:
        raise RuntimeError("the paper workspace has no target box")
    res = ik(robot, view_pose(scene.target, view_height), frame=robot.camera_frame, rng=rng,
             is_valid=checker.is_valid)
    if not res.success:
        raise RuntimeError("no collision-free IK solution for the paper's view pose")
    goal = np.asarray(res.q, dtype=float)
    lower, upper = robot.lower, robot.upper
    start = alt = None
    for _ in range(20000):
        q = rng.uniform(lower, upper)
        p = fk(robot, q)[:3, 3]
        if p[1] < -0.6 and p[2] < 1.1 and p[0] > 0.2 and checker.is_valid(q):
            if start is None:
                if not checker.check_motion(q, goal, 0.01):
                    start = q
            elif alt is None and p[0] > 0.6:
                alt = q
                break
    if start is None or alt is None:
        raise RuntimeError("no start configuration found for the paper's 6-D query")
    return BenchProblem(
        name="paper6d",
        robot="hp20d",
        family="paper",
        scene=scene,
        start=tuple(float(x) for x in start),
        goal=tuple(float(x) for x in goal),
        alt_goal=tuple(float(x) for x in alt),
    )


#: the 6-D narrow-passage families of ``servoplan bench 6d`` (HP20D): ``window`` (reach through an opening in a
#: wall) and ``slot`` (reach down into the gap between two cube stacks)
NARROW_FAMILIES = ("window", "slot")
#: the HP20D's forearm is a 0.20 m cylinder (radius 0.10) and its wrist a 0.15 x 0.14 x 0.13 m box: the openings are
#: drawn a little wider than that
WINDOW_SIDE = (0.29, 0.33)
SLOT_GAP = (0.225, 0.245)
#: a generated goal must stay valid under ``ROBUST_PROBES`` joint perturbations of this radius (rad, max-norm):
#: tight, but not a pocket of measure zero
NARROW_ROBUST_RADIUS = 0.02


def _aabb(name: str, lo: Sequence[float], hi: Sequence[float]) -> Obstacle:
    """An axis-aligned box from its lower and upper corners."""
    a, b = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return _box(name, (a + b) / 2, b - a)


def _robust(checker: Any, q: np.ndarray, rng: np.random.Generator, radius: float) -> bool:
    probes = q + rng.uniform(-radius, radius, size=(ROBUST_PROBES, q.size))
    return bool(checker.is_valid(q)) and bool(np.all(checker.is_valid_batch(probes)))


#: the HP20D's forearm axis at the zero configuration passes through this point (joint 4's origin, m)
HP20D_FOREARM_ROOT = (0.15, 0.0, 1.405)


def _reach_pose(target: Sequence[float]) -> np.ndarray:
    """A tool pose at ``target`` (m) whose approach axis (tool z) points away from the HP20D's forearm root, turned
    with the base towards the target: the forearm, the wrist and the tool then lie on one line (no wrist bend), the
    pose that fits through an opening on that line."""
    p = np.asarray(target, dtype=float)
    az = math.atan2(p[1], p[0])
    r0, _, z0 = HP20D_FOREARM_ROOT
    root = np.array([r0 * math.cos(az), r0 * math.sin(az), z0])
    z = (p - root) / np.linalg.norm(p - root)
    x = np.array([0.0, 0.0, 1.0]) - z[2] * z  # "up" as at the zero pose, made orthogonal to the approach
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, p
    return T


def narrow_passage_problem(family: str, seed: int) -> BenchProblem:
    """A seeded HP20D problem whose goal lies in a narrow passage, built from scene boxes (``NARROW_FAMILIES``).

    ``window``
        A 6 cm wall across the arm's front (x = 0.74-0.80 m, 2.6 m wide, 2.3 m high) with one square window of side
        ``WINDOW_SIDE`` (its centre 1.32-1.48 m high, within 0.15 m of the arm's axis). The goal reaches through
        it: the tool 0.20-0.30 m behind the wall on the window's axis, pointing away from the forearm's root
        (``_reach_pose``), so the forearm (0.20 m across) sits in the window.
    ``slot``
        Two stacks of 0.2 m cubes side by side in front of the arm (each 1 deep, 3 wide, 8 high: 0.2 x 0.6 x 1.6 m,
        front faces at x = 0.66-0.72 m), a vertical slot of width ``SLOT_GAP`` between them (open at the top,
        centred on the arm's axis y = 0, so it runs radially). The goal reaches through the slot: the tool
        0.15-0.25 m behind the stacks, 1.25-1.45 m high, pointing away from the forearm's root, the forearm in the
        slot over its 0.2 m depth.

    In both the start turns the base 1.2-1.5 rad to one side (in front of the obstacles), the other joints near
    zero. Everything is drawn once from ``seed`` (no redraws): the goal by IK from the zero configuration (the arm's
    front), accepted only when collision-free, robust to ``NARROW_ROBUST_RADIUS`` rad perturbations and facing the
    opening (|base joint| < 0.8 rad) with every joint within [-pi, pi] (no wrist flip, no extra turn of the
    tool joint); a seed whose draw fails raises ``RuntimeError`` instead of being replaced.
    Whether the straight joint motion start -> goal collides is not selected for either.
    """
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.kinematics import IKOptions, ik
    from servoplan.robot.model import load_robot

    if family not in NARROW_FAMILIES:
        raise InvalidRequest(f"unknown family '{family}' (known: {', '.join(NARROW_FAMILIES)})", field="family")
    robot = load_robot("hp20d")
    rng = np.random.default_rng([seed, 61 + NARROW_FAMILIES.index(family)])
    if family == "window":
        x0 = rng.uniform(0.74, 0.80)
        x1 = x0 + 0.06
        w = rng.uniform(*WINDOW_SIDE)
        yc, zc = rng.uniform(-0.15, 0.15), rng.uniform(1.32, 1.48)
        Y, Z = 1.3, 2.3
        obstacles = [
            _aabb("wall_left", (x0, -Y, 0.0), (x1, yc - w / 2, Z)),
            _aabb("wall_right", (x0, yc + w / 2, 0.0), (x1, Y, Z)),
            _aabb("wall_below", (x0, yc - w / 2, 0.0), (x1, yc + w / 2, zc - w / 2)),
            _aabb("wall_above", (x0, yc - w / 2, zc + w / 2), (x1, yc + w / 2, Z)),
        ]
        T = _reach_pose([x1 + rng.uniform(0.20, 0.30), yc, zc])
    else:
        edge, deep, wide, high = 0.2, 2, 3, 8  # each stack: 0.4 m deep (x), 0.6 m wide (y), 1.6 m high
        xs = rng.uniform(0.52, 0.56)  # the stacks' front face
        gap = rng.uniform(*SLOT_GAP)
        yc, zc = 0.0, rng.uniform(1.32, 1.48)  # the slot on the arm's axis: radial, like the forearm
        obstacles = []
        for side, sign in (("a", -1.0), ("b", 1.0)):
            for i in range(deep):
                for j in range(wide):
                    for k in range(high):
                        y = yc + sign * (gap / 2 + (j + 0.5) * edge)
                        obstacles.append(_box(f"stack_{side}_{i}_{j}_{k}", (xs + (i + 0.5) * edge, y, (k + 0.5) * edge),
                                              (edge, edge, edge)))
        T = _reach_pose([xs + deep * edge + rng.uniform(0.08, 0.14), yc, zc])
    scene = Scene(obstacles=obstacles, floor=Floor(z=0.0))
    checker = CollisionChecker(robot, scene)
    probe_rng = np.random.default_rng([seed, 67])

    def acceptable(q: np.ndarray) -> bool:  # facing the opening, no wrist flip, not in a pocket
        return abs(float(q[0])) < 0.8 and bool(np.all(np.abs(q) <= math.pi)) and _robust(
            checker, np.asarray(q, dtype=float), probe_rng, NARROW_ROBUST_RADIUS)

    res = ik(robot, T, q0=np.zeros(robot.nq), rng=rng, is_valid=acceptable, options=IKOptions(restarts=200))
    if not res.success:
        raise RuntimeError(f"{family} problem {seed}: no acceptable IK solution for the goal in the passage")
    goal = np.asarray(res.q, dtype=float)
    side = 1.0 if rng.random() < 0.5 else -1.0
    start = np.array([side * rng.uniform(1.2, 1.5), rng.uniform(-0.3, 0.1), rng.uniform(-0.3, 0.1), 0.0,
                      rng.uniform(-0.5, 0.5), 0.0])
    if not _robust(checker, start, probe_rng, ROBUST_RADIUS):
        raise RuntimeError(f"{family} problem {seed}: the drawn start is not robustly collision-free")
    return BenchProblem(
        name=f"hp20d_{family}_{seed:03d}",
        robot="hp20d",
        family=family,
        scene=scene,
        start=tuple(float(x) for x in start),
        goal=tuple(float(x) for x in goal),
    )


#: the paper-sized 2-D map (Fig. 3): a 10 x 10 rectangle with convex polygons, vertices counter-clockwise
PAPER2D_BOUNDS = ((0.0, 10.0), (0.0, 10.0))
PAPER2D_POLYGONS: tuple[tuple[tuple[float, float], ...], ...] = (
    ((1.2, 1.0), (3.0, 1.4), (2.6, 3.2), (1.0, 2.6)),
    ((4.0, 0.0), (5.2, 0.0), (5.2, 4.2), (4.0, 4.6)),
    ((6.6, 1.2), (8.8, 1.8), (7.6, 3.4)),
    ((1.0, 4.4), (3.4, 4.0), (3.2, 5.6), (1.4, 6.2)),
    ((4.6, 5.6), (6.2, 5.0), (7.0, 6.4), (5.8, 7.6), (4.4, 7.0)),
    ((7.6, 4.4), (9.4, 4.0), (10.0, 5.4), (8.2, 6.2)),
    ((1.6, 7.4), (3.6, 7.0), (3.0, 9.4)),
    ((6.6, 8.4), (8.8, 7.6), (9.2, 9.2), (7.2, 9.6)),
)
PAPER2D_START = (0.5, 0.5)
PAPER2D_GOAL = (9.5, 9.5)


def paper2d_problem() -> BenchProblem:
    """The paper-sized 2-D problem: point robot from the bottom-left to the top-right corner of a 10 x 10 map."""
    scene = Scene(polygons=[[list(v) for v in poly] for poly in PAPER2D_POLYGONS])
    return BenchProblem(
        name="paper2d",
        robot="point2d",
        family="paper",
        scene=scene,
        start=PAPER2D_START,
        goal=PAPER2D_GOAL,
        alt_goal=(9.5, 0.5),
        bounds=PAPER2D_BOUNDS,
    )


# ----------------------------------------------------------------------------------------------------------------
# output: CSV, markdown, OMPL log


def write_csv(path: Path, rows: Sequence[dict[str, Any]], fields: Sequence[str] | None = None) -> Path:
    """Write dict rows as CSV (columns: ``fields`` or the union of the rows' keys in first-seen order)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fields is None:
        seen: dict[str, None] = {}
        for r in rows:
            for k in r:
                seen.setdefault(k, None)
        fields = list(seen)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(fields), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt_csv(r.get(k)) for k in fields})
    return path


def read_csv(path: Path) -> list[dict[str, Any]]:
    """Rows of a CSV written by ``write_csv``, numbers converted back (int, then float; empty stays ``""``)."""
    def conv(v: str) -> Any:
        for typ in (int, float):
            try:
                return typ(v)
            except ValueError:
                pass
        return v

    with Path(path).open(newline="") as fh:
        return [{k: conv(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _fmt_csv(v: Any) -> Any:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.6g}"
    if isinstance(v, dict | list):
        import json

        return json.dumps(v, separators=(",", ":"))
    return "" if v is None else v


def fmt(v: Any, digits: int = 3) -> str:
    """A table cell: floats with ``digits`` significant digits, ``-`` for nan/None."""
    if v is None:
        return "-"
    if isinstance(v, float | np.floating):
        x = float(v)
        if not math.isfinite(x):
            return "-"
        if abs(x) >= 10 ** digits:
            return f"{x:.0f}"
        return f"{x:.{digits}g}"
    return str(v)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]], digits: int = 3) -> str:
    """A GitHub-flavoured markdown table (numbers right-aligned)."""
    cells = [[fmt(c, digits) for c in row] for row in rows]
    numeric = [all(isinstance(r[i], int | float | np.number) for r in rows) if rows else False
               for i in range(len(headers))]
    out = ["| " + " | ".join(headers) + " |",
           "|" + "|".join("---:" if numeric[i] else "---" for i in range(len(headers))) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in cells]
    return "\n".join(out) + "\n"


#: OMPL's ``PlannerStatus`` enum as ``Benchmark`` writes it (index = enum value)
OMPL_STATUS = ("Unknown status", "Invalid start", "Invalid goal", "Unrecognized goal type", "Timeout",
               "Approximate solution", "Exact solution", "Crash", "Abort", "Infeasible")
#: the contract's status names -> OMPL ``PlannerStatus`` values
STATUS_TO_OMPL = {
    "SUCCESS": 6, "TIMED_OUT": 4, "START_STATE_IN_COLLISION": 1, "GOAL_IN_COLLISION": 2,
    "GOAL_STATE_INVALID": 2, "NO_IK_SOLUTION": 2, "PLANNING_FAILED": 0, "INVALID_ROBOT": 7,
    "INVALID_REQUEST": 7,
}
#: per-run properties written for every run (name, SQL type) and how to get them from a ``Run``
RUN_PROPERTIES: tuple[tuple[str, str, Callable[[Run], Any]], ...] = (
    ("time", "REAL", lambda r: r.time_s),
    ("solved", "BOOLEAN", lambda r: int(r.solved)),
    ("status", "ENUM", lambda r: STATUS_TO_OMPL.get(r.status, 0)),
    ("approximate solution", "BOOLEAN", lambda r: 0),
    ("correct solution", "BOOLEAN", lambda r: int(bool(r.extra.get("path_valid", r.solved)) and r.solved)),
    ("simplified solution length", "REAL", lambda r: r.path_length if r.solved else math.nan),
    ("simplified solution segments", "INTEGER", lambda r: max(r.path_nodes - 1, 0) if r.solved else math.nan),
    ("collision checks", "INTEGER", lambda r: r.collision_checks),
    ("wall time", "REAL", lambda r: r.wall_s),
)


@dataclass
class PlannerRuns:
    """One planner configuration's runs in an OMPL benchmark log."""

    name: str
    runs: list[Run]
    common: dict[str, Any] = field(default_factory=dict)
    extra_properties: dict[str, str] = field(default_factory=dict)  # name -> SQL type, values from run.extra


def _log_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return str(v)


def write_ompl_log(
    path: Path,
    experiment: str,
    planners: Sequence[PlannerRuns],
    *,
    time_limit: float,
    seed: int,
    setup: str,
    total_time: float,
    memory_limit_mb: float = 4096.0,
    properties: dict[str, tuple[str, Any]] | None = None,
    start_time: _dt.datetime | None = None,
) -> Path:
    """Write runs in OMPL's benchmark log format (readable by ``ompl_benchmark_statistics``).

    Parameters
    ----------
    path
        The ``.log`` file to write.
    experiment
        Experiment name (no newlines).
    planners
        Planner configurations with their runs; run ``i`` of every planner should be the same problem.
    time_limit
        Time limit per run (s).
    seed
        The problem-set seed.
    setup
        Free text describing the set-up (goes into the ``<<<| |>>>`` block).
    total_time
        Seconds spent collecting the data.
    properties
        Extra experiment properties ``name -> (SQL type, value)`` (e.g. ``{"robot": ("VARCHAR(32)", "ur5")}``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    props = properties or {}
    start = start_time or _dt.datetime.now(_dt.UTC).replace(tzinfo=None)
    runs_per_planner = max((len(p.runs) for p in planners), default=0)
    lines: list[str] = []
    from importlib.metadata import version

    lines.append(f"OMPL version {version('ompl')}")
    lines.append(f"Experiment {experiment.replace(chr(10), ' ')}")
    lines.append(f"{len(props)} experiment properties")
    for name, (typ, value) in props.items():
        lines.append(f"{name} {typ} = {value}")
    lines.append(f"Running on {socket.gethostname() or 'UNKNOWN'}")
    lines.append(f"Starting at {start.isoformat()}")
    lines.append("<<<|")
    lines.extend(setup.rstrip("\n").splitlines())
    lines.append("|>>>")
    lines.append("<<<|")
    lines.append(f"{platform.processor() or platform.machine()} ({platform.platform()})")
    lines.append("|>>>")
    lines.append(f"{int(seed)} is the random seed")
    lines.append(f"{float(time_limit)} seconds per run")
    lines.append(f"{float(memory_limit_mb)} MB per run")
    lines.append(f"{runs_per_planner} runs per planner")
    lines.append(f"{float(total_time)} seconds spent to collect the data")
    lines.append("1 enum type")
    lines.append("status|" + "|".join(OMPL_STATUS))
    lines.append(f"{len(planners)} planners")
    for p in planners:
        lines.append(p.name)
        common = dict(sorted(p.common.items()))
        lines.append(f"{len(common)} common properties")
        for k, v in common.items():
            lines.append(f"{k} = {v}")
        names = [(n, t) for n, t, _ in RUN_PROPERTIES] + list(p.extra_properties.items())
        lines.append(f"{len(names)} properties for each run")
        for n, t in names:
            lines.append(f"{n} {t}")
        lines.append(f"{len(p.runs)} runs")
        for r in p.runs:
            values = [_log_value(get(r)) for _, _, get in RUN_PROPERTIES]
            values += [_log_value(r.extra.get(n)) for n in p.extra_properties]
            lines.append("".join(v + "; " for v in values))
        lines.append(".")
    path.write_text("\n".join(lines) + "\n")
    return path


# ----------------------------------------------------------------------------------------------------------------
# plots


def figure(ncols: int = 1, nrows: int = 1, width: float = 6.4, height: float = 4.2):
    """A matplotlib figure on the Agg backend (never opens a window); returns ``(fig, axes)``."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False)
    return fig, axes


def save_figure(fig: Any, path: Path) -> Path:
    """Save a figure as PNG (130 dpi, tight) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def errorbar_series(ax: Any, x: Sequence[float], series: dict[str, Sequence[Sequence[float]]],
                    ylabel: str, xlabel: str, title: str | None = None, logy: bool = False,
                    scale: float = 1.0) -> None:
    """One line per series: the median of each x's samples, bars from the 25th to the 75th percentile.

    ``series[label][i]`` holds the samples at ``x[i]`` (x on a categorical axis); ``scale`` multiplies every
    value (e.g. 1e3 for ms). Medians and quartiles, not mean ± sd: planning times are heavy-tailed.
    """
    pos = np.arange(len(x))
    n = max(len(series), 1)
    width = 0.18
    for j, (label, samples) in enumerate(series.items()):
        m = np.array([median(s) * scale for s in samples])
        lo = np.array([percentile(s, 25) * scale for s in samples])
        hi = np.array([percentile(s, 75) * scale for s in samples])
        yerr = np.vstack([np.nan_to_num(m - lo), np.nan_to_num(hi - m)])
        off = (j - (n - 1) / 2) * width * 0.5
        ax.errorbar(pos + off, m, yerr=yerr, marker="o", capsize=3, label=label)
    ax.set_xticks(pos, [str(v) for v in x])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel + " (median, bars p25-p75)")
    if logy:
        ax.set_yscale("log")
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3, which="both")
    if len(series) > 1:
        ax.legend(fontsize=8)


def stacked_bars(ax: Any, x: Sequence[Any], stages: dict[str, Sequence[float]], ylabel: str, xlabel: str,
                 title: str | None = None) -> None:
    """Stacked bars: ``stages[name][i]`` is the (mean) time of a stage at ``x[i]``."""
    pos = np.arange(len(x))
    bottom = np.zeros(len(x))
    for name, vals in stages.items():
        v = np.nan_to_num(np.asarray(vals, dtype=float))
        ax.bar(pos, v, bottom=bottom, label=name, width=0.6)
        bottom += v
    ax.set_xticks(pos, [str(v) for v in x])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)


def write_text(path: Path, text: str) -> Path:
    """Write a text file, creating its folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
