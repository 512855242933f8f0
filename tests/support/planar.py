"""The Lazy PRM on the paper's 2-D point robot, set up as a user sets it up: a ``PlanarChecker`` over
``[0, 10]²``, its OMPL context, the planner (obstacle vertices as enhancement seeds) in ``og.SimpleSetup``."""

from __future__ import annotations

from typing import Any

import numpy as np
from ompl import geometric as og

from servoplan.planners.lazy_prm import LazyPRM, LazyPRMOptions
from servoplan.planners.ompl_bridge import make_context
from servoplan.robot.checking.planar import PlanarChecker

BOUNDS = [[0, 10], [0, 10]]


def planar_setup(polys: list, start: list[float], goal: list[float], options: LazyPRMOptions | None = None,
                 seed: int = 0) -> tuple[PlanarChecker, Any, LazyPRM, og.SimpleSetup]:
    """(checker, OMPL context, planner, SimpleSetup) for a query among the polygons ``polys``."""
    checker = PlanarChecker(BOUNDS, polys)
    ctx = make_context(checker)
    planner = LazyPRM(ctx.si, options, rng=np.random.default_rng(seed))
    planner.set_vertex_seeds(checker.obstacle_vertices())
    ss = og.SimpleSetup(ctx.si)
    ss.setPlanner(planner)
    ss.setStartAndGoalStates(ctx.state(start), ctx.state(goal))
    return checker, ctx, planner, ss
