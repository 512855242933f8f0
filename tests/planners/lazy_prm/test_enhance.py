"""Node enhancement on a narrow passage: the first lazy roadmap cannot connect the query, enhancement adds nodes
around first-collision seeds and obstacle-vertex seeds, and the path it then finds is free under the exact test."""

import numpy as np
import pytest
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from servoplan.planners.lazy_prm import LazyPRM, LazyPRMOptions
from servoplan.planners.ompl_bridge import path_array
from servoplan.robot.checking.planar import PlanarChecker
from tests.support.planar import planar_setup

ou.setLogLevel(ou.LOG_WARN)
_PS = ob.PlannerStatus.PlannerStatusType
#: a wall across the map at x = 4.8-5.2 with one gap 0.3 wide at y = 6.0-6.3: start left, goal right
GAP = [[[4.8, 0.0], [5.2, 0.0], [5.2, 6.0], [4.8, 6.0]], [[4.8, 6.3], [5.2, 6.3], [5.2, 10.0], [4.8, 10.0]]]
START, GOAL = [1.0, 2.0], [9.0, 2.0]
#: small roadmaps: with 20 uniform nodes an edge through a 0.3-wide gap (0.4 long) is unlikely
SMALL = {"initial_nodes": 20, "max_nearest_neighbors": 8}
#: the paper's 2-D setting: segments sampled at f_ss(n), the final check at the minimum step
PAPER = {"sampled_segments": True, "min_step": 0.01, "certify_step": 0.01, "swept_certify": False, "shortcut": False,
         "pull": False, "node_neighbourhood": 0}


def _solve(options: LazyPRMOptions, seed: int, time_s: float = 10.0) -> tuple[PlanarChecker, LazyPRM, og.SimpleSetup,
                                                                             object]:
    checker, _, planner, ss = planar_setup(GAP, START, GOAL, options, seed)
    status = ss.solve(time_s)
    return checker, planner, ss, status.getStatus()


def _exactly_free(checker: PlanarChecker, P: np.ndarray) -> bool:
    """Every segment of ``P`` free under the planar checker's exact (Cyrus-Beck) segment test."""
    return all(checker.first_collision(P[i], P[i + 1]).valid for i in range(P.shape[0] - 1))


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_enhancement_fires_on_a_narrow_gap_with_both_seed_kinds_and_the_path_is_exactly_free(mode: str) -> None:
    extra = PAPER if mode == "paper" else {}
    fired = 0
    for seed in range(3):
        # the same seed without enhancement: the first roadmap leaves the query unsolved
        _, fixed, _, status = _solve(LazyPRMOptions(enhance=False, **SMALL, **extra), seed)
        assert status == _PS.ABORT and fixed.stats.enhancements == 0 and fixed.last_path is None
        checker, planner, ss, status = _solve(LazyPRMOptions(**SMALL, **extra), seed)
        assert status == _PS.EXACT_SOLUTION
        st = planner.stats
        assert st.enhancements >= 1
        kinds = {k for k, _ in planner.seed_history}
        assert {"collision", "vertex"} <= kinds
        nodes = st.extra["enhancement_nodes"]
        assert nodes["collision"] > 0 and nodes["vertex"] > 0 and nodes["uniform"] == 50 * st.enhancements
        seeds = st.extra["enhancement_seeds"]
        assert seeds["collision"] == sum(c.shape[0] for k, c in planner.seed_history if k == "collision")
        assert seeds["vertex"] == sum(c.shape[0] for k, c in planner.seed_history if k == "vertex")
        for kind, centres in planner.seed_history:
            if kind == "collision":  # first-collision points lie in (or on) the wall
                assert not checker.is_valid_batch(centres).any()
        P = path_array(ss.getSolutionPath(), 2)
        np.testing.assert_array_equal(P[0], START)
        np.testing.assert_array_equal(P[-1], GOAL)
        assert _exactly_free(checker, P)
        # the path goes through the gap (the only way across the wall)
        cross = [i for i in range(len(P) - 1) if (P[i][0] - 5.0) * (P[i + 1][0] - 5.0) <= 0]
        for i in cross:
            t = (5.0 - P[i][0]) / (P[i + 1][0] - P[i][0])
            assert 6.0 < P[i][1] + t * (P[i + 1][1] - P[i][1]) < 6.3
        fired += 1
    assert fired == 3


def test_enhancement_bookkeeping_matches_the_roadmap_growth() -> None:
    """The nodes ``enhancement_nodes`` counts are the nodes the roadmap gained beyond the first roadmap."""
    o = LazyPRMOptions(**SMALL)
    _, planner, _, status = _solve(o, seed=1)
    assert status == _PS.EXACT_SOLUTION
    g = planner.roadmap
    first = o.initial_nodes + 2  # uniform nodes, start, goal
    assert sum(planner.stats.extra["enhancement_nodes"].values()) == g.n - first


def test_seed_kinds_switched_off_add_no_seed_nodes() -> None:
    _, planner, _, status = _solve(LazyPRMOptions(collision_seeds=False, vertex_seeds=False, **SMALL), seed=0)
    assert status == _PS.EXACT_SOLUTION and planner.stats.enhancements >= 1
    nodes = planner.stats.extra["enhancement_nodes"]
    assert nodes.get("collision", 0) == 0 and nodes.get("vertex", 0) == 0 and nodes["uniform"] > 0
    assert not planner.seed_history and "enhancement_seeds" in planner.stats.extra
    assert planner.stats.extra["enhancement_seeds"] == {}
