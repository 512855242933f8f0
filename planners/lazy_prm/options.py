"""``LazyPRMOptions`` (the planner's parameters, validated on construction), ``LazyPRMStats`` (what a solve spent)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

from servoplan.contract.errors import InvalidRequest

HEURISTICS = ("euclidean", "weighted")
#: graph searches: ``auto`` (the default: A* in up to 3 dimensions, and above when compiled; else Dijkstra),
#: ``dijkstra`` (scipy's compiled Dijkstra: faster on arm roadmaps than the Python A*, docs/benchmarks/search.md) or
#: ``astar`` (A* with the metric distance to the goal as heuristic: faster in 2-D and 3-D, and no scipy import)
SEARCHES = ("auto", "dijkstra", "astar")


def _num(obj: Any, name: str, lo: float, hi: float, integer: bool = False, lo_open: bool = False,
         hi_open: bool = False) -> None:
    v = getattr(obj, name)
    ok = isinstance(v, int) if integer else isinstance(v, int | float)
    if isinstance(v, bool) or not ok or not math.isfinite(v):
        raise InvalidRequest(f"must be a finite {'integer' if integer else 'number'}", field=f"planner_options.{name}")
    if (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
        raise InvalidRequest(f"must be in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}, got {v}",
                             field=f"planner_options.{name}")


@dataclass(frozen=True)
class LazyPRMOptions:
    """Parameters of ``LazyPRM`` (OMPL's names where OMPL has one). Units: rad for arms, map units for point2d.

    Attributes
    ----------
    initial_nodes : uniform nodes of the first roadmap, [2, 1e6]. Default 100.
    max_nearest_neighbors : k, connections tried per node (OMPL's name), [1, 1000]. Default 10.
        (100 / 10 instead of 300 / 15 and the paper's ~500 / 10: a small first roadmap that node enhancement grows
        where the search fails. Against 300 / 15, interleaved in one process, cold queries take 0.72x the time on
        ``servoplan bench compare``'s HP20D problems, 0.77x on its UR5 problems and 0.79x (geometric mean) on an
        MBM sample, ``cage`` included.)
    range : connection radius in the cost metric (OMPL's name); 0 = ``RANGE_FACTOR`` x the space's maximum
        extent, [0, 1e6]. Default 0.
    initial_step : f_ss(0), the first edge-check step (max-norm), (0, 1e3]. Default 0.32.
    step_decay : factor per candidate path in f_ss(n) = max(min_step, initial_step * step_decay**n), (0, 1].
        Default 0.5.
    min_step : the floor of f_ss (max-norm), (0, 1e3]. Default 0.04: every edge on a candidate path is verified
        down to it during the search; the accepted path is then certified at ``certify_step``. (0.32 / 0.04
        instead of 0.16 / 0.01, the steps until 2026-12-20: on ``servoplan bench compare``'s
        sets ~31 % (HP20D) and ~33 % (UR5) fewer collision checks per cold query, docs/benchmarks.md section 4.
        With ``final_min_step_check`` off, ``min_step`` is the only verification: set it to the resolution you
        need.)
    certify_step : the resolution of the final check of the accepted path and of its shortcuts (max-norm),
        (0, min_step]. Default 0.002: five times finer than the contract's 0.01, so a re-check at 0.002 finds
        no grazing contact that a 0.01 discretisation can step over.
    variable_step : use f_ss(n); ``False`` checks every edge at ``min_step`` at once (Bohlin-Kavraki). Default True.
    final_min_step_check : re-check the accepted path at ``certify_step`` before returning it. Default True.
    swept_certify : run that final check continuously where the checker can. On a sphere-stage checker
        (``SegmentCertifier``, the default checker of arms) each edge is proven free everywhere, not only at its
        points: cells of ``certify_step`` (8x that at first, halved where their padded spheres touch) are cleared
        by padded spheres, the checker's free tables and coal with padded margins; a cell nothing clears has its
        centre tested exactly and is halved down to ``certify_step`` / 16, below which its edge fails (a contact
        or a graze closer than that cell's padding). Else, with padded-clearance interval tests
        (``robot.checking.swept``) on cells of at least the certifier's ``min_points`` fine points and the
        ``certify_step`` points elsewhere. Default True (ignored by checkers with exact segment tests, point2d's);
        ``False``: the ``certify_step`` points only.
    exact_neighbourhood : with an exact vectorised segment test (point2d), also test the unverified edges within
        this many hops of a candidate's nodes in the same call as the candidate's own (fewer search-and-check
        rounds; 0 = the candidate only), [0, 10]. Default 2.
    node_neighbourhood : with a sampled checker (arms), also check up to this many unchecked roadmap neighbours of a
        candidate's nodes in the batch that checks the candidate's own unchecked nodes, the most promising first
        (smallest cost from the start + metric distance to the goal): a node check costs ~5-20 us inside the
        batch, a search-and-check round ~0.5-1 ms, and the next candidates usually detour through those nodes.
        The invalid ones are removed with the candidate's. 0 = the paper's rule (the candidate's nodes only),
        [0, 10000]. Default 16.
    edge_neighbourhood : with a sampled checker (arms), also check at the first level f_ss(0), in the batch of a
        candidate's own edges, up to this many unverified roadmap edges at one hop from its nodes, the most promising
        first (``EdgeChecking.near_edges``); the colliding ones are removed with the candidate's: fewer
        search-and-check rounds where many edges collide, for more checks. 0 = off, [0, 10000]. Default 0: at 32,
        interleaved on an MBM sample, ``cage`` took 0.65x the time with 300 / 15 initial roadmaps, but with the
        100 / 10 defaults the whole sample took 1.04-1.09x (more checks than the rounds saved cost at ~20-50 us per
        check); worth trying with a faster checker.
    sampled_segments : test segments at sampled points (the f_ss(n) schedule, then the final check at
        ``certify_step``) even when the checker has an exact segment test (point2d): the paper's 2-D setting. With
        an arm's checker (always sampled) it changes nothing. Default False (point2d's segments are tested exactly).
    enhance : run node enhancement when the search finds no path; ``False`` keeps the first roadmap fixed, and a
        query it cannot connect fails (``PLANNING_FAILED``): the ablation that shows what enhancement buys.
        Default True.
    collision_seeds : sample enhancement nodes around first-collision points of failed edges. Default True.
    vertex_seeds : sample enhancement nodes around obstacle-vertex seeds (``set_vertex_seeds``). Default True.
    enhance_uniform : uniform nodes per enhancement round, [0, 1e6]. Default 50.
    nodes_per_seed : nodes per collision seed per round, [0, 1000]. Default 4.
    nodes_per_vertex : nodes per vertex seed per round, [0, 1000]. Default 1.
    max_vertex_seeds : vertex seeds used per round (a random subset when there are more), [0, 1e6]. Default 64.
    seed_spread : standard deviation of seed nodes as a fraction of each dimension's range, (0, 1]. Default 0.05.
    heuristic : ``euclidean`` or ``weighted`` (``joint_weights``; default weights n, n-1, ..., 1 over n: proximal
        joints move more of the arm). The edge cost uses the same metric, so A* stays optimal. Default euclidean.
    joint_weights : per-dimension weights for ``weighted`` (positive), or None.
    shortcut : shorten the accepted path (greedy vertex reduction, new segments verified at ``certify_step``)
        before its fine check. Default True.
    pull : after the shortcut, pull each interior node towards its neighbours' midpoint when that shortens the
        path's max-norm length by >= ``pull_min_gain`` (``pull``; sampled checkers only). Default True.
    pull_min_gain : the fraction of the local max-norm length (u -> v -> w) a pull must save, (0, 1). Default 0.1.
        Pulling is what keeps the paths as short as the smoothed paths of OMPL's planners (compare bench, median
        length: UR5 7.85 rad with 0.1, 9.4 with 0.4, 10.6 without pulling; RRTConnect 7.84), for 3-8 % of the
        UR5's cold time. On the HP20D it costs more (0.1: ~1.1-1.17x the cold time and ~1.17x the warm one
        against 0.4 or no pulling) for paths ~4 % shorter (docs/benchmarks.md section 4).
    max_iterations : candidate paths + enhancements per query before giving up, [1, 1e7]. Default 100000.
    search : the graph search, ``dijkstra`` (scipy's compiled Dijkstra), ``astar`` (A* with the metric distance
        to the goal, an admissible heuristic) or ``auto``. Both return a shortest path; Dijkstra is faster on arm
        roadmaps though it settles every reachable node (docs/benchmarks/search.md), A* in 2-D and 3-D, where its
        heuristic is tight (and it needs no scipy). ``auto``: A* in up to 3 dimensions, and above when the compiled
        kernels are loaded; Dijkstra above otherwise.
        Default auto.
    direct : before building or searching the roadmap, try the straight motion from start to goal: its coarse
        points first (f_ss(0), f_ss(1): a colliding direct motion costs a few checks, and its first collision
        becomes a seed), then the same certification as every returned path (``certify_step``, swept or exact).
        When it passes the answer is that one segment (``stats.direct``) and no roadmap is built. The segment
        stays in the roadmap as an edge, valid or removed. Default True.
    compiled_lane : on a checker with a compiled sphere stage (``SphereTableChecker``), run the search-and-check
        loop in compiled code (``lane``): the same searches, checks and verdicts, with Python called back only for
        the configurations coal settles; on an exact segment checker (point2d, ``SegmentTableChecker``) the same
        with the exact candidate tests (``lane.exact_lane_run``). ``False`` runs every step in Python (the
        ablation). Default True.
    """

    initial_nodes: int = 100
    max_nearest_neighbors: int = 10
    range: float = 0.0
    initial_step: float = 0.32
    step_decay: float = 0.5
    min_step: float = 0.04
    certify_step: float = 0.002
    variable_step: bool = True
    final_min_step_check: bool = True
    swept_certify: bool = True
    exact_neighbourhood: int = 2
    node_neighbourhood: int = 16
    edge_neighbourhood: int = 0
    sampled_segments: bool = False
    enhance: bool = True
    collision_seeds: bool = True
    vertex_seeds: bool = True
    enhance_uniform: int = 50
    nodes_per_seed: int = 4
    nodes_per_vertex: int = 1
    max_vertex_seeds: int = 64
    seed_spread: float = 0.05
    heuristic: str = "euclidean"
    joint_weights: tuple[float, ...] | None = None
    shortcut: bool = True
    pull: bool = True
    pull_min_gain: float = 0.1
    max_iterations: int = 100_000
    search: str = "auto"
    direct: bool = True
    compiled_lane: bool = True

    def __post_init__(self) -> None:
        _num(self, "initial_nodes", 2, 1_000_000, integer=True)
        _num(self, "max_nearest_neighbors", 1, 1000, integer=True)
        _num(self, "range", 0.0, 1e6)
        _num(self, "initial_step", 0.0, 1e3, lo_open=True)
        _num(self, "step_decay", 0.0, 1.0, lo_open=True)
        _num(self, "min_step", 0.0, 1e3, lo_open=True)
        _num(self, "certify_step", 0.0, 1e3, lo_open=True)
        if self.certify_step > self.min_step:
            raise InvalidRequest("must be <= min_step", field="planner_options.certify_step")
        _num(self, "enhance_uniform", 0, 1_000_000, integer=True)
        _num(self, "nodes_per_seed", 0, 1000, integer=True)
        _num(self, "nodes_per_vertex", 0, 1000, integer=True)
        _num(self, "max_vertex_seeds", 0, 1_000_000, integer=True)
        _num(self, "seed_spread", 0.0, 1.0, lo_open=True)
        _num(self, "max_iterations", 1, 10_000_000, integer=True)
        _num(self, "exact_neighbourhood", 0, 10, integer=True)
        _num(self, "node_neighbourhood", 0, 10_000, integer=True)
        _num(self, "edge_neighbourhood", 0, 10_000, integer=True)
        _num(self, "pull_min_gain", 0.0, 1.0, lo_open=True, hi_open=True)
        for name in ("variable_step", "final_min_step_check", "swept_certify", "collision_seeds", "vertex_seeds",
                     "shortcut", "pull", "direct", "compiled_lane"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidRequest("must be true or false", field=f"planner_options.{name}")
        if self.search not in SEARCHES:
            raise InvalidRequest(f"must be one of {', '.join(SEARCHES)}", field="planner_options.search")
        if self.heuristic not in HEURISTICS:
            raise InvalidRequest(f"must be one of {', '.join(HEURISTICS)}", field="planner_options.heuristic")
        if self.initial_step < self.min_step:
            raise InvalidRequest("must be >= min_step", field="planner_options.initial_step")
        if self.enhance_uniform == 0 and self.nodes_per_seed == 0 and self.nodes_per_vertex == 0:
            raise InvalidRequest("enhancement would add no nodes", field="planner_options.enhance_uniform")
        if self.joint_weights is not None:
            w = self.joint_weights
            if not isinstance(w, tuple | list) or not all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in w
            ):
                raise InvalidRequest("must be a list of positive numbers", field="planner_options.joint_weights")
            object.__setattr__(self, "joint_weights", tuple(float(x) for x in w))

    def step_for(self, n: int) -> float:
        """f_ss(n): the edge-check step of the n-th candidate path (``min_step`` when ``variable_step`` is off)."""
        if not self.variable_step:
            return self.min_step
        return max(self.min_step, self.initial_step * self.step_decay ** max(0, n))

    def levels_upto(self, n: int) -> list[float]:
        """The distinct steps f_ss(0) > f_ss(1) > ... > f_ss(n), coarse to fine (``[min_step]`` without
        ``variable_step``). The schedule reaches ``min_step`` after a few iterations, so this is short and does not
        grow with n."""
        if not self.variable_step:
            return [self.min_step]
        out: list[float] = []
        for i in range(max(0, n) + 1):
            s = self.step_for(i)
            if out and s >= out[-1]:
                break  # at min_step (or step_decay = 1): constant from here on
            out.append(s)
        return out

    @classmethod
    def for_space(cls, dim: int, extent: float, longest_valid_segment: float) -> LazyPRMOptions:
        """Options for a user's OMPL space that servoplan knows nothing about (``LazyPRM(si)`` without options).

        The steps follow the space: ``certify_step`` is its longest valid segment (``si``'s state validity checking
        resolution x the maximum extent: the spacing of OMPL's ``DiscreteMotionValidator``, measured by the space's
        distance), the search floor ``min_step`` 2x that and the first step ``initial_step`` 8x (at most a quarter
        of the extent). The roadmap follows the dimension: ``50 * 3**(dim - 2)`` uniform nodes (50 in 2-D, 150 in
        3-D, at most 300), ``2 + 2 * dim`` neighbours (at most 15), ``10 * dim`` uniform nodes per enhancement.
        No shortcut and no pull: like OMPL's planners the answer is the roadmap path, for ``ss.simplifySolution()``
        to shorten (on ``servoplan bench ompl-user``'s maps the shortcut's failed segments cost 30-90 % more
        validity calls). No neighbour node checks (``node_neighbourhood`` 0, the paper's rule): on a user's space
        every check is one call of the user's function, not a row of a batch, and on those maps the 16 neighbours
        cost 5-18 % more calls for no fewer rounds.
        """
        if not (isinstance(dim, int) and dim >= 1):
            raise InvalidRequest("must be a positive integer", field="dimension")
        if not (math.isfinite(extent) and extent > 0 and math.isfinite(longest_valid_segment)
                and longest_valid_segment > 0):
            raise InvalidRequest("the space needs finite bounds and a positive validity checking resolution",
                                 field="space")
        cert = float(longest_valid_segment)
        nodes = 20 if dim == 1 else min(300, 50 * 3 ** (dim - 2))
        return cls(initial_nodes=nodes, max_nearest_neighbors=min(15, 2 + 2 * dim),
                   certify_step=cert, min_step=2 * cert, initial_step=max(2 * cert, min(8 * cert, 0.25 * extent)),
                   enhance_uniform=min(50, 10 * dim), shortcut=False, pull=False, node_neighbourhood=0)

    @classmethod
    def from_json(cls, data: Any, prefix: str = "planner_options") -> LazyPRMOptions:
        """Options from a JSON object; unknown keys and bad values raise ``InvalidRequest`` naming the field."""
        if data is None:
            return cls()
        if not isinstance(data, dict):
            raise InvalidRequest("expected an object", field=prefix)
        names = {f.name for f in fields(cls)}
        for key in data:
            if key not in names:
                raise InvalidRequest(f"unknown option (known: {', '.join(sorted(names))})", field=f"{prefix}.{key}")
        values = dict(data)
        if isinstance(values.get("joint_weights"), list):
            values["joint_weights"] = tuple(values["joint_weights"])
        return cls(**values)


@dataclass
class LazyPRMStats:
    """What one ``solve`` spent: seconds per stage, counts."""

    roadmap_s: float = 0.0
    search_s: float = 0.0
    collision_s: float = 0.0
    enhancement_s: float = 0.0
    collision_checks: int = 0
    candidates: int = 0
    enhancements: int = 0
    removed_nodes: int = 0
    removed_edges: int = 0
    nodes: int = 0
    edges: int = 0
    reused_roadmap: bool = False
    #: the answer is the direct motion (``LazyPRMOptions.direct``): no roadmap was searched
    direct: bool = False
    #: seconds spent trying the direct motion (its checks included)
    direct_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def stages(self) -> dict[str, float]:
        """Seconds per stage in the contract's ``stages_s`` form (``direct``: the direct-motion attempt)."""
        return {"direct": self.direct_s, "roadmap": self.roadmap_s, "search": self.search_s,
                "collision": self.collision_s, "enhancement": self.enhancement_s}


__all__ = ["HEURISTICS", "SEARCHES", "LazyPRMOptions", "LazyPRMStats"]
