"""What the bench tests share: run a bench through the CLI and read back its CSV and PNG outputs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from PIL import Image

from servoplan.cli import main


def read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a bench's CSV as dicts."""
    with path.open() as fh:
        return list(csv.DictReader(fh))


def assert_plot(path: Path) -> None:
    """``path`` is a real plot: a PNG of a readable size that is not a blank canvas (a plot has many colours)."""
    with Image.open(path) as im:
        assert im.format == "PNG"
        assert im.size[0] >= 400 and im.size[1] >= 300
        assert len(im.convert("RGB").getcolors(maxcolors=1 << 16) or range(1 << 16)) > 20


def run_bench(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    """``servoplan bench ARGV`` in-process; it must exit 0; its last JSON line on stdout."""
    assert main(["bench", *argv]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("{")]
    return json.loads(lines[-1])
