"""``bench/report.py``: the header line (machine, command, UTC date, commit) and the ``<!-- bench:NAME -->`` blocks
of the document beside the output folder; a real bench run (``servoplan bench cli``) refreshes its block."""

from __future__ import annotations

import datetime as dt
import json
import re
import subprocess
import sys
from pathlib import Path

from servoplan.bench import report
from servoplan.commands.bench import BENCHES

DOC = """# Benchmarks

Prose the lead wrote.

<!-- bench:cli -->
old cli table
<!-- /bench:cli -->

Between the blocks.

<!-- bench:compare -->
old compare table
<!-- /bench:compare -->
"""


def test_the_header_names_machine_command_date_and_commit() -> None:
    when = dt.datetime(2026, 12, 23, 19, 5, tzinfo=dt.UTC)
    line = report.header("servoplan bench cli --quick", when=when, commit="abc1234")
    assert line.startswith(f"Machine: {report.cpu_model()}, ")
    assert re.search(r", \d+ cores?;", line)
    assert "command: `servoplan bench cli --quick`" in line
    assert "date: 2026-12-23 19:05 UTC" in line and "commit: `abc1234`" in line
    # a local time is written in UTC
    cet = dt.datetime(2026, 12, 23, 20, 5, tzinfo=dt.timezone(dt.timedelta(hours=1)))
    assert "date: 2026-12-23 19:05 UTC" in report.header("x", when=cet, commit="c")


def test_the_commit_is_the_checkout_s_head() -> None:
    head = subprocess.run(["git", "-C", str(report.ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    commit = report.git_commit()
    assert head.startswith(commit.removesuffix("+dirty"))
    assert report.git_commit(Path("/")) == "unknown"


def test_the_command_line_is_written_as_a_user_types_it() -> None:
    assert report.command_line(["/venv/bin/servoplan", "bench", "cli", "--out", "a b"]) == \
        "servoplan bench cli --out 'a b'"
    assert report.command_line(["/repo/servoplan/cli.py", "bench", "2d"]) == "servoplan bench 2d"


def test_a_summary_goes_into_the_document_and_the_full_report_beside_it(tmp_path: Path) -> None:
    doc = tmp_path / "docs" / "benchmarks.md"
    doc.parent.mkdir()
    doc.write_text(DOC)
    out = tmp_path / "docs" / "benchmarks"
    report.write_report(out, "compare", "| long |\n|---|\n| report |\n", summary="| short |\n|---|\n| 1 |",
                        command="servoplan bench compare")
    block = report.block_pattern("compare").search(doc.read_text()).group(2)
    assert "| short |" in block and "| long |" not in block and "(benchmarks/compare.md)" in block
    assert "| long |" in (out / "compare.md").read_text() and "| short |" not in (out / "compare.md").read_text()


def test_first_table_takes_the_first_table_only() -> None:
    md = "# Title\n\nProse.\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\nMore.\n\n| c |\n|---|\n| 3 |\n"
    assert report.first_table(md) == "| a | b |\n|---|---|\n| 1 | 2 |"
    assert report.first_table("no table") == "no table"


def test_a_report_replaces_only_its_own_block(tmp_path: Path) -> None:
    doc = tmp_path / "docs" / "benchmarks.md"
    doc.parent.mkdir()
    doc.write_text(DOC)
    out = tmp_path / "docs" / "benchmarks"
    path = report.write_report(out, "cli", "| a |\n|---|\n| 1 |\n", command="servoplan bench cli")
    assert path == out / "cli.md"
    text = path.read_text()
    assert text.startswith("Machine: ") and "command: `servoplan bench cli`" in text and text.endswith("| 1 |\n")
    updated = doc.read_text()
    block = f"{text.strip()}\n\nFull report: [`benchmarks/cli.md`](benchmarks/cli.md)."
    assert "old cli table" not in updated and f"<!-- bench:cli -->\n{block}\n<!-- /bench:cli -->" in updated
    assert "old compare table" in updated and "Prose the lead wrote." in updated and "Between the blocks." in updated
    # a second run replaces the block again: the document does not grow
    report.write_report(out, "cli", "| a |\n|---|\n| 2 |\n", command="servoplan bench cli")
    again = doc.read_text()
    assert "| 1 |" not in again and "| 2 |" in again and again.count("<!-- bench:cli -->") == 1
    assert len(again.splitlines()) == len(updated.splitlines())


def test_no_document_or_no_block_touches_nothing(tmp_path: Path) -> None:
    out = tmp_path / "elsewhere"
    report.write_report(out, "cli", "table")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["elsewhere"]
    doc = tmp_path / "docs" / "benchmarks.md"
    doc.parent.mkdir()
    doc.write_text("# Benchmarks\n\n<!-- bench:compare -->\nx\n<!-- /bench:compare -->\n")
    before = doc.read_text()
    report.write_report(tmp_path / "docs" / "benchmarks", "ibvs", "table", filename="ibvs.md")
    assert doc.read_text() == before
    assert not report.replace_block(tmp_path / "missing.md", "cli", "x")


def test_every_bench_writes_its_markdown_through_the_report_helper() -> None:
    for name, module in BENCHES.items():
        source = (report.ROOT / "bench" / f"{module.rsplit('.', 1)[1]}.py").read_text()
        if module == "servoplan.bench.mission":  # one section per robot, each with its own run's header
            assert "report.replace_block(" in source and "report.machine()" in source
            continue
        assert "write_report(out, " in source, f"bench {name} does not use bench.report.write_report"


def test_a_bench_run_refreshes_its_block_in_the_document(tmp_path: Path) -> None:
    doc = tmp_path / "docs" / "benchmarks.md"
    doc.parent.mkdir()
    doc.write_text(DOC)
    out = tmp_path / "docs" / "benchmarks"
    r = subprocess.run([sys.executable, "-m", "servoplan.cli", "bench", "cli", "--runs", "1", "--out", str(out)],
                       capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert set(summary["commands"]) >= {"servoplan --version", "servoplan plan examples/point2d_problem.json"}
    assert all(c["failed_runs"] == 0 for c in summary["commands"].values())
    block = report.block_pattern("cli").search(doc.read_text()).group(2)
    assert f"command: `servoplan bench cli --runs 1 --out {out}`" in block
    assert "| servoplan --version |" in block and "old cli table" not in block
    link = "\n\nFull report: [`benchmarks/cli.md`](benchmarks/cli.md)."
    assert block.strip() == (out / "cli.md").read_text().strip() + link
    assert (out / "cli.csv").is_file()
