"""``servoplan demo``: argument checking (the full mission in the viewer is exercised in tests/web)."""

from __future__ import annotations

import json

from servoplan.cli import main


def test_demo_rejects_negative_hold(capsys) -> None:
    assert main(["demo", "--hold", "-1", "--no-wait"]) == 2
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "hold" in json.dumps(out)


def test_demo_is_listed_with_examples(capsys) -> None:
    try:
        main(["demo", "--help"])
    except SystemExit as exc:
        assert exc.code == 0
    text = capsys.readouterr().out
    assert "--pause-at" in text and "servoplan demo" in text
