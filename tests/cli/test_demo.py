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


def test_demo_runs_the_mission_live_on_the_ur5() -> None:
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "servoplan.cli", "demo", "--robot", "ur5", "--port", "0", "--no-wait", "--hold", "0",
         "--no-env-map", "--features", "truth"],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [json.loads(line) for line in proc.stdout.strip().splitlines()]
    assert lines[0]["url"].startswith("http://127.0.0.1:")
    mission = lines[-1]["mission"]
    assert mission["status"] == "CONVERGED" and mission["final_error_px"] < 1.0
    assert [s["name"] for s in mission["stages"]][:3] == ["plan", "execute", "servo"]
    assert len(mission["final"]) == 6  # the UR5's joints


def test_demo_rejects_an_unknown_robot(capsys) -> None:
    try:
        main(["demo", "--robot", "kuka", "--no-wait"])
    except SystemExit as exc:
        assert exc.code == 2
    assert "--robot" in capsys.readouterr().err
