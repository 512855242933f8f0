"""The ``servoplan`` command line: one sub-command per module in ``servoplan.commands``.

Each command module exposes ``NAME``, ``HELP``, ``EPILOG`` (examples), ``add_arguments(parser)`` and
``run(args) -> int``. JSON results go to stdout, logs to stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import logging
import sys
import time
from collections.abc import Callable, Iterator

from servoplan import __version__
from servoplan.contract.errors import EXIT_BAD_REQUEST, ServoplanError

#: sub-commands in the order ``--help`` lists them
COMMANDS = ["plan", "check", "servo", "mission", "bench", "serve", "worker", "demo", "urdf", "srdf", "ik", "schema"]

EXAMPLES = """examples:
  servoplan plan problem.json                     plan with the Lazy PRM, print the result JSON
  servoplan plan problem.json --planner rrtconnect --time 2 --out result.json
  servoplan check problem.json                    collision verdict per entry of "configs"
  servoplan servo servo.json --plot out/          IBVS in the kinematic simulation, with plots
  servoplan mission mission.json                  plan -> execute -> servo, with recovery
  servoplan bench checker --quick                 collision-checker micro-benchmark
  servoplan serve --port 8000                     HTTP service + viewer
  servoplan worker --queue-url redis://host:6379/0 --database-url postgresql://...   run queued jobs
  servoplan urdf hp20d > hp20d.urdf               the URDF the checker uses
  servoplan schema problem                        the JSON Schema of a problem file
"""


def _load(name: str):
    return importlib.import_module(f"servoplan.commands.{name}")


def selected_command(argv: list[str]) -> str | None:
    """The sub-command ``argv`` asks for (its first positional word), or ``None`` (``--help``, ``--version``)."""
    for word in argv:
        if word in ("-h", "--help", "--version"):
            return None
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(only: str | None = None, *, complete: bool = True) -> argparse.ArgumentParser:
    """The top-level parser with every available sub-command.

    Every sub-command is listed (with its ``HELP``); its own arguments are added for all of them when
    ``complete``, else only for ``only``. A command module imports its heavy dependencies in ``run`` and the
    arguments of ``servoplan bench`` import every benchmark module, so ``main`` builds just the command in use.
    """
    parser = argparse.ArgumentParser(
        prog="servoplan",
        description="Lazy PRM planning and eye-in-hand IBVS for industrial arms.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"servoplan {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output on stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            mod = _load(name)
        except ModuleNotFoundError as exc:
            if exc.name != f"servoplan.commands.{name}":
                raise
            continue
        p = sub.add_parser(
            name,
            help=mod.HELP,
            description=mod.HELP,
            epilog=getattr(mod, "EPILOG", None),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        if complete or name == only:
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def emit_json(obj: object) -> None:
    """Write a JSON document to stdout (indented when a person is reading it)."""
    indent = 2 if sys.stdout.isatty() else None
    sys.stdout.write(json.dumps(obj, indent=indent) + "\n")
    sys.stdout.flush()


class _Ticker:
    """A ``should_stop`` callable that never stops; each call counts one tick of a progress bar.

    The bar is redrawn at most every 0.1 s, so a caller polling it in a tight loop (OMPL's termination
    condition) pays one clock read per call.
    """

    def __init__(self, progress: object, task: int) -> None:
        self._progress, self._task = progress, task
        self.calls = 0
        self._shown = 0
        self._next = 0.0

    def __call__(self) -> bool:
        self.calls += 1
        now = time.monotonic()
        if now >= self._next:
            self._next = now + 0.1
            self._progress.update(self._task, completed=self.calls)  # type: ignore[attr-defined]
        return False


@contextlib.contextmanager
def progress_ticker(description: str, total: int | None = None) -> Iterator[Callable[[], bool]]:
    """A progress bar on stderr (only when stderr is a terminal) driven by a ``should_stop`` callable.

    Parameters
    ----------
    description : the bar's label.
    total : expected number of calls (e.g. a servo's ``max_iterations + 1``); ``None`` = indeterminate.

    Yields
    ------
    A callable to pass as ``should_stop``; it always returns ``False``.
    """
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(file=sys.stderr)
    columns = [TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn()]
    if total is not None:
        columns.insert(2, TextColumn("{task.completed}/{task.total}"))
    with Progress(*columns, console=console, transient=True, disable=not console.is_terminal) as progress:
        task = progress.add_task(description, total=total)
        yield _Ticker(progress, task)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``servoplan`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(selected_command(argv), complete=False)
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_BAD_REQUEST
    try:
        return int(args._run(args) or 0)
    except ServoplanError as exc:
        emit_json({"status": exc.status, "message": str(exc), "field": exc.field})
        logging.getLogger("servoplan").error("%s", exc)
        return EXIT_BAD_REQUEST
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
