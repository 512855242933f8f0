"""``servoplan bench NAME``: the benchmarks. Each lives in its own module with ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; results go under ``docs/benchmarks/``."""

from __future__ import annotations

import argparse
import importlib

NAME = "bench"
HELP = "run a benchmark (the paper's experiments, comparisons, micro-benchmarks)"
EPILOG = """examples:
  servoplan bench checker --quick      collision-checker cost per configuration
  servoplan bench 2d                   the paper's 2-D Lazy PRM experiment (Figs. 4-6)
  servoplan bench 6d --quick           the paper's HP20D experiment (Figs. 9-11), small subset
  servoplan bench compare              Lazy PRM vs OMPL planners on seeded HP20D/UR5 problems
  servoplan bench search               the Lazy PRM's graph search: Dijkstra vs A*
  servoplan bench ibvs                 ViSP's IBVS tutorial cases, rolls, full-pipeline starts
  servoplan bench queue                missions per minute through the Redis queue, 1 vs 2 workers
  servoplan bench grid --queue-url redis://... --database-url postgresql://...   a planner grid fanned out
  servoplan bench cli                  CLI start-up times (--version, --help, a point2d plan)
  servoplan bench trajectory           timed trajectories vs rest-to-rest trapezoids (limits, collisions)
  servoplan bench ompl-user            LazyPRM(si) on a user's OMPL maps vs RRTConnect and PRM
"""

#: bench name -> module implementing it
BENCHES = {
    "checker": "servoplan.bench.checker",
    "2d": "servoplan.bench.paper2d",
    "6d": "servoplan.bench.paper6d",
    "compare": "servoplan.bench.compare",
    "search": "servoplan.bench.search",
    "mbm": "servoplan.bench.mbm",
    "ibvs": "servoplan.bench.ibvs",
    "mission": "servoplan.bench.mission",
    "service": "servoplan.bench.service",
    "queue": "servoplan.bench.queue",
    "grid": "servoplan.bench.grid",
    "cli": "servoplan.bench.cli",
    "spheres": "servoplan.bench.spheres",
    "trajectory": "servoplan.bench.trajectory",
    "ompl-user": "servoplan.bench.ompl_user",
}


def _available() -> dict[str, object]:
    mods = {}
    for name, path in BENCHES.items():
        try:
            mods[name] = importlib.import_module(path)
        except ModuleNotFoundError as exc:
            if exc.name != path:
                raise
    return mods


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One sub-parser per available benchmark."""
    sub = parser.add_subparsers(dest="bench", metavar="NAME", required=True)
    for name, mod in _available().items():
        p = sub.add_parser(
            name,
            help=mod.HELP,
            description=mod.HELP,
            epilog=getattr(mod, "EPILOG", None),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.add_argument("--quick", action="store_true", help="a small subset (used by the tests)")
        p.add_argument("--out", default="docs/benchmarks", help="output folder (default: docs/benchmarks)")
        mod.add_arguments(p)
        p.set_defaults(_bench_run=mod.run)


def run(args: argparse.Namespace) -> int:
    """Dispatch to the chosen benchmark."""
    return int(args._bench_run(args) or 0)
