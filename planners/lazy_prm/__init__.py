"""Lazy PRM with the paper's improvements (variable per-edge step, min-step recheck, vertex seeds) as an OMPL planner.

References: R. Bohlin and L. E. Kavraki, "Path planning using lazy PRM", ICRA 2000, doi:10.1109/ROBOT.2000.844107;
Maldonado-Valencia et al., "Planning and visual-servoing for robotic manipulators in ROS", 2022 (sections 2.2,
3.1: the variable step f_ss(n) stored per edge, the minimum-step recheck, obstacle vertices as seeds).

The algorithm (``LazyPRM.solve``)
    0. Direct motion (``direct``, ``direct.DirectMotion``): the straight motion from start to goal, its coarse
       points at f_ss(0) first, then certified exactly as step 5 certifies a path. When it passes, that segment is
       the answer (``stats.direct``) and no roadmap is built or touched (on a warm roadmap its new end nodes wait
       unconnected, ``unjoined``); otherwise it stays in the roadmap as a removed edge (its first collision a seed)
       and the query goes on.
    1. Lazy roadmap: ``initial_nodes`` uniform samples plus start and goal, each connected to its
       ``max_nearest_neighbors`` nearest nodes within ``range`` (one pass over all of them; on a warm roadmap a
       new query's start and goal join with their own k nearest); nothing is collision-checked when built.
    2. The shortest path on the roadmap (``heuristic``: Euclidean or weighted joint metric, the metric of the
       edge costs), by scipy's compiled Dijkstra on a CSR cost matrix kept across searches (a removal sets the
       edge's entries to ``inf``), or by A* with the metric distance to the goal as its admissible heuristic over
       the same arrays (``search``: ``auto``, the default, is A* in up to 3 dimensions, where it needs no scipy,
       and Dijkstra above; the two measured in docs/benchmarks/search.md).
    3. Check the candidate path's unchecked **nodes** (all at once); remove every invalid one and go to 2.
    4. Check its **edges** at the step ``f_ss(n) = max(min_step, initial_step · step_decay**n)`` where n counts
       the candidate paths of this query whose edges were checked (one rejected on its nodes in step 3 does not
       refine the step: A/B on the warm HP20D query 0.957x, 420 -> 382 checks), coarse to fine: level f_ss(0),
       then f_ss(1), ..., f_ss(n), each level one batch call over all of the path's edges, stopping after the first
       level at which an edge collides.
       Each edge stores the points already verified and resumes from them (it never re-checks a point); every
       colliding edge found is removed, its first colliding point (walking from the start) becomes a seed, and
       we go to 2.
    5. The path passed at step f_ss(n): shorten it (``shortcut``: greedy vertex reduction; with a sampling
       checker a new segment becomes a roadmap edge accepted at the coarse levels f_ss(0), f_ss(1), and each
       interior node is then pulled towards its neighbours' midpoint when that shortens the path's max-norm
       length by >= ``pull_min_gain`` (default 10 %; ``pull``, switch ``pull``), because the fine check costs one
       point per ``certify_step`` of it), then check every edge of the path at ``certify_step``
       (``final_min_step_check``): on an arm's default checker each edge is proven free continuously (the
       checker's ``certify_segment``: cells of ``certify_step`` cleared by padded spheres and coal with padded
       margins, halved where they fail); else the fine points of all its edges together, in batch calls in the
       path's order (8 points, then twice as many each time), with padded interval tests instead on cells of >= 20
       fine points. An edge that fails is removed (seed) and we go to 2; otherwise the path is the solution.

Exact segment tests (point2d)
    ``PlanarChecker`` tests segments exactly (``first_collision_batch``). With ``final_min_step_check`` on, the
    final check is exact anyway, so the exact test is moved forward: in step 4 every unverified edge of the
    candidate is tested exactly, all in one vectorised call, and when some of its nodes are invalid the edges
    between its valid nodes are tested in the same round. f_ss(n) then sits at its limit 0 (the stored step of
    an exactly tested edge is 0) and the step schedule has no effect in 2-D; it still applies with
    ``final_min_step_check`` off (the ablation that shows a coarse step jumping a thin wall) and to
    ``check_edge`` calls. The shortcut tests all candidate segments from a node in one vectorised call.
    ``sampled_segments`` hides the exact test (``engine.SampledSegments``): segments are then checked at sampled
    points like an arm's, at f_ss(n) and finally at ``certify_step``, the paper's 2-D setting
    (``servoplan bench 2d``'s paper mode, with ``min_step = certify_step = 0.01``).
    6. When A* finds no path: **node enhancement**: ``enhance_uniform`` uniform nodes, ``nodes_per_seed``
       Gaussian nodes around each collision seed, ``nodes_per_vertex`` around each obstacle-vertex seed
       (``set_vertex_seeds``), all connected lazily; go to 2. (``enhance`` off: the query fails instead.) The
       nodes added per kind and the seeds used per kind are counted in ``stats.extra`` (``enhancement_nodes``,
       ``enhancement_seeds``), and a solved query records the searched path's node count before shortcut and pull
       (``raw_path_nodes``, the paper's path size); ``plan()`` passes the three on in the result's ``stats``.

Resolution and point counts
    An edge of max-norm length L has the fixed finest level N = ceil(L / certify_step) intervals (N - 1 interior
    points; the end nodes are checked as nodes). At step s the edge checks the interior points whose index is
    a multiple of k = max(1, floor(s / (L / N))); a coarse level never adds points the finest level does not
    have, so verifying an edge completely costs exactly N - 1 point checks however many levels it went
    through (no power-of-two overshoot). ``edge_info(u, v)["step"]`` is the finest step already verified.
    During the search edges go down to ``min_step`` (0.04 by default); the accepted path is certified at
    ``certify_step`` (0.002 by default, 5x finer than the contract's 0.01: a 0.01 discretisation can step over
    grazing contacts of a few micrometres on long arm edges, which a 0.002 re-check then finds). The search does
    not go below 0.04 because the certification does the fine work better (padded interval tests clear whole
    stretches, ``swept_certify``) and on the edges that survive: refining candidate edges down to 0.01 was mostly
    spent on edges the shortcut then replaced.

A user's own OMPL space
    ``LazyPRM(si)`` on a ``SpaceInformation`` that ``ompl_bridge.make_context`` did not build (a user's
    ``RealVectorStateSpace`` and Python validity function) measures edge steps by the space's distance (``l2``)
    and, without options, sizes itself from the space (``LazyPRMOptions.for_space``): ``certify_step`` is the
    space's longest valid segment, so every returned segment is checked at exactly the points OMPL's
    ``DiscreteMotionValidator`` checks (``si.checkMotion`` passes on it); ``LazyPRM.certificate`` says what was
    proved. Measured against RRTConnect and PRM in ``servoplan bench ompl-user``.

Vertex seeds in 6-D are configurations, not workspace points: the planner only sees configuration space, so the
caller maps obstacle vertices to joint space (``servoplan.planners.api.arm_vertex_seeds``: sampled configurations
whose tool point lies within 0.2 m of a vertex) and passes them with ``set_vertex_seeds``. In 2-D the polygon
vertices are used directly.

Departures from Bohlin-Kavraki (each switchable): the variable step (B-K check at one fixed step), the final
min-step check, vertex seeds, and the shortcut (with node pulling) before certification. Like OMPL's LazyPRM
(and unlike the B-K paper) all invalid nodes of a candidate are removed at once.

The package, by concern: ``options`` (``LazyPRMOptions``, ``LazyPRMStats``), ``graph`` (the roadmap's arrays and
search matrix), ``roadmap`` (connecting nodes), ``search`` (Dijkstra / A*), ``direct`` (the direct motion),
``edges`` (checking candidates), ``kernels`` (the compiled A*, level points, verdict marking, path edges and k
nearest neighbours, loaded where they pay: a user's OMPL space, a process with numba loaded, ``load_kernels()``;
numpy and Python versions with the same results otherwise), ``lane`` (the search-and-check loop compiled around
a sphere-stage checker's kernel, loaded with a checker that has one),
``certify`` (the final check), ``shortcut`` (shortcut and pull), ``enhance`` (node enhancement), ``planner`` (the OMPL
``Planner`` class that combines them, with ``solve``).
"""

from __future__ import annotations

import sys
from types import SimpleNamespace

from servoplan.planners.lazy_prm import kernels, lane
from servoplan.planners.lazy_prm.options import HEURISTICS, SEARCHES, LazyPRMOptions, LazyPRMStats
from servoplan.planners.lazy_prm.planner import RANGE_FACTOR, LazyPRM
from servoplan.planners.lazy_prm.search import ASTAR_MAX_DIM


def load_kernels() -> SimpleNamespace:
    """Load the compiled kernels (``kernels.load``), the exact lane of point2d's polygons (``lane.load_exact``) and,
    in a process that uses a sphere-stage checker (its kernel module imported), the compiled lane (``lane.load``):
    ~0.1 s from numba's cache, ~10-30 s the first time on a machine; returns ``kernels.compiled()``. A long-lived
    process calls it at start-up."""
    k = kernels.load()
    lane.load_exact()
    if "servoplan.robot.checking.sphere_kernel" in sys.modules:
        lane.load()
    return k


def warm_imports(dim: int = 6) -> None:
    """Import scipy's k-d tree and graph search now (~0.2 s once per process), e.g. at scene set-up, so that the
    first query's time does not include it; a no-op for spaces of up to 3 dimensions (``search.ASTAR_MAX_DIM``),
    whose searches are A* and whose components are found in numpy: only a roadmap grown past
    ``roadmap.MATRIX_MAX`` imports scipy's k-d tree, when it needs it. The compiled kernels are loaded by
    ``load_kernels`` (``kernels.load``: ~0.5 s once per process), which a long-lived process calls at start-up."""
    if dim <= ASTAR_MAX_DIM:
        return
    import scipy.sparse.csgraph  # noqa: F401
    import scipy.spatial  # noqa: F401


__all__ = ["HEURISTICS", "RANGE_FACTOR", "SEARCHES", "LazyPRM", "LazyPRMOptions", "LazyPRMStats", "load_kernels",
           "warm_imports"]
