"""The one way every bench writes its markdown report: a header line with the machine (CPU model, cores), the exact
command, the UTC date and the git commit, then the bench's tables.

``write_report(out, "compare", body)`` writes ``out/compare.md``. When the markdown file named after the output
folder exists beside it (``docs/benchmarks/`` -> ``docs/benchmarks.md``) and holds the block
``<!-- bench:compare -->`` ... ``<!-- /bench:compare -->``, the block's content is replaced by the same report, so
the document always shows the latest run of each bench; the prose around the blocks is left as it is. A run
into any other folder (a test's temporary folder) touches no document.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import re
import shlex
import subprocess
import sys
from pathlib import Path

#: the repository (or installed package) root: where ``git`` is asked for the commit
ROOT = Path(__file__).resolve().parents[1]


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else what ``platform`` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return " ".join(line.split(":", 1)[1].split())
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def machine() -> str:
    """``<CPU model>, <n> cores`` (the cores this process may use)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return f"{cpu_model()}, {cores} core{'s' if cores != 1 else ''}"


def git_commit(root: Path = ROOT) -> str:
    """The short commit hash of ``root``'s checkout (``+dirty`` with uncommitted changes outside ``docs/``), or
    ``unknown``."""
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=10", "HEAD"], capture_output=True,
                              text=True, timeout=10, stdin=subprocess.DEVNULL)
        if head.returncode != 0:
            return "unknown"
        # bench outputs under docs/ do not make the code dirty
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--", ".",
                                 ":(exclude)docs"],
                                capture_output=True, text=True, timeout=30, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head.stdout.strip() + ("+dirty" if status.stdout.strip() else "")


def command_line(argv: list[str] | None = None) -> str:
    """The command that is running, as a user would type it (``servoplan bench ...``)."""
    argv = list(sys.argv if argv is None else argv)
    if argv and Path(argv[0]).name in ("servoplan", "cli.py", "__main__.py", "-m", "-c"):
        argv = ["servoplan", *argv[1:]]
    return shlex.join(argv)


def header(command: str | None = None, when: dt.datetime | None = None, commit: str | None = None) -> str:
    """The report's first line: machine, command, UTC date and commit."""
    when = (when or dt.datetime.now(dt.UTC)).astimezone(dt.UTC)
    return (f"Machine: {machine()}; command: `{command or command_line()}`; "
            f"date: {when:%Y-%m-%d %H:%M} UTC; commit: `{commit or git_commit()}`.")


def block_pattern(name: str) -> re.Pattern[str]:
    """The ``<!-- bench:NAME -->`` ... ``<!-- /bench:NAME -->`` block of one bench in a document."""
    n = re.escape(name)
    return re.compile(rf"(<!--\s*bench:{n}\s*-->)(.*?)(<!--\s*/bench:{n}\s*-->)", re.DOTALL)


def replace_block(doc: Path, name: str, text: str) -> bool:
    """Put ``text`` between the markers of bench ``name`` in ``doc``; ``False`` (untouched) if either is missing."""
    doc = Path(doc)
    if not doc.is_file():
        return False
    original = doc.read_text()
    pattern = block_pattern(name)
    if pattern.search(original) is None:
        return False
    updated = pattern.sub(lambda m: f"{m.group(1)}\n{text.strip()}\n{m.group(3)}", original, count=1)
    if updated != original:
        doc.write_text(updated)
    return True


def document_for(out: Path) -> Path:
    """The document whose blocks a run into ``out`` updates: ``<out>.md`` beside the folder."""
    out = Path(out).resolve()
    return out.parent / f"{out.name}.md"


def first_table(markdown: str) -> str:
    """The first markdown table of ``markdown`` (its header, rule and rows), or ``markdown`` when it has none."""
    lines = markdown.splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("|")), None)
    if start is None:
        return markdown
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return "\n".join(lines[start:end])


def write_report(out: Path, name: str, body: str, *, filename: str | None = None, command: str | None = None,
                 summary: str | None = None) -> Path:
    """Write ``out/<filename or name>.md`` (header line, blank line, ``body``) and update ``bench:<name>``'s block
    in ``document_for(out)`` when that document and block exist: the header, then ``summary`` (the bench's one
    current table) when given, else ``body``, and a link to the full report. Returns the report's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    head = header(command)
    path = out / (filename or f"{name}.md")
    path.write_text(head + "\n\n" + body.strip() + "\n")
    doc = document_for(out)
    block = head + "\n\n" + (summary if summary is not None else body).strip()
    block += f"\n\nFull report: [`{out.name}/{path.name}`]({out.name}/{path.name})."
    replace_block(doc, name, block)
    return path
