"""``servoplan bench cli``: how fast the command line answers (``--version``, ``--help``, ``plan --help``, a point2d
plan), each run ``--runs`` times as a fresh process, beside the bare interpreter start (``python -c pass``) on the
same machine in the same run.

Reports per command the median and best wall time, the median CPU time (user + system of the child), the ratio
of the median to the interpreter's, and the targets (``--version``/``--help`` <= 0.2 s, a point2d plan <= 0.5 s,
medians of wall time). The cores are shared, so the load average is recorded beside the figures. Writes
``cli.csv`` and ``cli.md`` under ``--out`` and a JSON summary on stdout.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from servoplan.bench.report import write_report

HELP = "CLI start-up: --version, --help, plan --help and a point2d plan as fresh processes"
EPILOG = """examples:
  servoplan bench cli --quick          3 runs of each command
  servoplan bench cli --runs 20        the figure in docs/benchmarks.md
"""

#: the point2d example problem (in the repository; the bench needs a checkout)
POINT2D = Path(__file__).resolve().parents[1] / "examples" / "point2d_problem.json"
#: (label, argv after ``python``, target median wall s or None)
CASES: list[tuple[str, list[str], float | None]] = [
    ("python -c pass", ["-c", "pass"], None),
    ("servoplan --version", ["-m", "servoplan.cli", "--version"], 0.2),
    ("servoplan --help", ["-m", "servoplan.cli", "--help"], 0.2),
    ("servoplan plan --help", ["-m", "servoplan.cli", "plan", "--help"], 0.2),
    ("servoplan plan examples/point2d_problem.json", ["-m", "servoplan.cli", "plan", str(POINT2D)], 0.5),
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the CLI bench."""
    parser.add_argument("--runs", type=int, default=None, help="runs of each command (default 10; quick 3)")


def time_process(argv: list[str]) -> tuple[float, float, int]:
    """Run ``python ARGV`` once; (wall s, CPU s of the child, exit code)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, *argv], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          stdin=subprocess.DEVNULL, timeout=300)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.returncode


def run(args: argparse.Namespace) -> int:
    """Time every case, write the outputs, print the JSON summary."""
    from servoplan.bench import common as C
    from servoplan.cli import emit_json
    from servoplan.contract.errors import InvalidRequest

    runs = args.runs or (3 if args.quick else 10)
    if not 1 <= runs <= 1000:
        raise InvalidRequest("between 1 and 1000", field="runs")
    load0 = round(os.getloadavg()[0], 2)
    samples: dict[str, list[tuple[float, float, int]]] = {label: [] for label, _, _ in CASES}
    for _ in range(runs):  # interleaved, so a change of load hits every case alike
        for label, argv, _ in CASES:
            samples[label].append(time_process(argv))
    load1 = round(os.getloadavg()[0], 2)
    base = statistics.median(w for w, _, _ in samples[CASES[0][0]])
    rows: list[dict[str, Any]] = []
    for label, _, target in CASES:
        walls = [w for w, _, _ in samples[label]]
        med = statistics.median(walls)
        rows.append({
            "command": label, "runs": runs, "median_wall_s": med, "best_wall_s": min(walls),
            "median_cpu_s": statistics.median(c for _, c, _ in samples[label]),
            "vs_python": med / base if base > 0 else float("nan"), "target_s": target,
            "met": None if target is None else med <= target,
            "failed_runs": sum(code != 0 for _, _, code in samples[label]),
        })
    out = Path(args.out)
    C.write_csv(out / "cli.csv", rows)
    table = C.markdown_table(
        ["command", "median wall (s)", "best wall (s)", "median CPU (s)", "x python start", "target (s)", "met"],
        [[r["command"], r["median_wall_s"], r["best_wall_s"], r["median_cpu_s"], r["vs_python"],
          "-" if r["target_s"] is None else r["target_s"], "-" if r["met"] is None else ("yes" if r["met"] else "no")]
         for r in rows], digits=3)
    write_report(out, "cli", table + f"\n{runs} runs of each command, interleaved; load average {load0} before, "
                                       f"{load1} after.\n")
    summary = {"bench": "cli", "runs": runs, "load": [load0, load1],
               "commands": {r["command"]: {k: r[k] for k in ("median_wall_s", "best_wall_s", "median_cpu_s",
                                                               "target_s", "met", "failed_runs")} for r in rows}}
    emit_json(summary)
    return 0 if all(r["failed_runs"] == 0 for r in rows) else 1
