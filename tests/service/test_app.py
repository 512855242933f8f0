"""The app factory in-process (TestClient inside ``with`` so the lifespan runs), settings and JSON logs."""

from __future__ import annotations

import importlib.util
import io
import json
import logging
import re
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from servoplan.service.app import create_app
from servoplan.service.logging import JsonFormatter, request_id_var
from servoplan.service.settings import Settings

SERVICE = Path(__file__).resolve().parents[2] / "service"


def test_settings_read_the_prefixed_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("SERVOPLAN_PORT", "9123")
    monkeypatch.setenv("SERVOPLAN_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("SERVOPLAN_API_KEY", "long-enough-key")
    s = Settings()
    assert s.port == 9123 and s.host == "127.0.0.1" and s.db_path == tmp_path / "servoplan.sqlite3"
    assert s.api_key.get_secret_value() == "long-enough-key" and "long-enough-key" not in repr(s)
    monkeypatch.setenv("SERVOPLAN_API_KEY", "short")
    with pytest.raises(ValidationError, match="api_key"):
        Settings()
    monkeypatch.setenv("SERVOPLAN_API_KEY", "")  # empty = unset
    assert Settings().api_key is None
    with pytest.raises(ValidationError, match="workers"):
        Settings(workers=0)


def test_no_import_time_singletons_in_the_service():
    for path in SERVICE.rglob("*.py"):
        text = path.read_text()
        assert not re.search(r"^(app|settings|engine|store)\s*=", text, re.M), path
        if path.name not in ("settings.py", "bench.py"):  # bench.py starts the service as a subprocess
            assert "os.environ" not in text, path


def test_json_log_lines_carry_the_request_id():
    buf = io.StringIO()
    handler = logging.StreamHandler(buf)
    handler.setFormatter(JsonFormatter())
    log = logging.getLogger("servoplan.test.json")
    log.addHandler(handler)
    log.propagate = False
    token = request_id_var.set("rid-1")
    try:
        log.warning("hello %s", "world", extra={"status": 200})
    finally:
        request_id_var.reset(token)
    line = json.loads(buf.getvalue())
    assert line["msg"] == "hello world" and line["request_id"] == "rid-1" and line["status"] == 200
    assert line["level"] == "WARNING"


def test_testclient_scene_round_trip_and_404_detail(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, workers=1))) as c:
        r = c.post("/scenes", json={"name": "tc", "scene": {"floor": {"z": 0.0}}})
        assert r.status_code == 201 and r.json()["scene"]["floor"] == {"z": 0.0}
        missing = c.get("/scenes/none")
        assert missing.status_code == 404 and missing.json()["message"] == "Scene not found"
        assert missing.json()["request_id"] == missing.headers["x-request-id"]
        assert c.post("/jobs/sleep", json={}).status_code == 405  # test jobs are off by default
    # a second app on the same folder sees the stored scene (no state outside the data dir)
    with TestClient(create_app(Settings(data_dir=tmp_path, workers=1))) as c:
        assert [s["name"] for s in c.get("/scenes").json()["data"]] == ["tc"]


@pytest.mark.skipif(importlib.util.find_spec("servoplan.web.viewer") is None, reason="no viewer module yet")
def test_viewer_redirect_when_the_viewer_runs(tmp_path):
    settings = Settings(data_dir=tmp_path, workers=1, viewer=True, viewer_port=0)
    with TestClient(create_app(settings)) as c:
        assert c.get("/health").json()["viewer"] == "/viewer/"
        r = c.get("/viewer", follow_redirects=False)
        assert r.status_code == 307 and r.headers["location"] == "/viewer/"
        page = c.get("/viewer/")
        assert page.status_code == 200 and "text/html" in page.headers["content-type"] and b"<html" in page.content
        assert c.app.state.viewer.host == "127.0.0.1"  # viser on loopback: reachable only through the service


@pytest.mark.skipif(importlib.util.find_spec("servoplan.web.viewer") is None, reason="no viewer module yet")
def test_viewer_work_obeys_the_routes_limits(tmp_path):
    import time

    settings = Settings(data_dir=tmp_path, workers=1, viewer=True, viewer_port=0, max_planning_time=2.0,
                        max_job_time=0.5)
    with TestClient(create_app(settings)) as c:
        controls = c.app.state.viewer.controls
        assert controls.time_budget.max == 2.0 and controls.time_budget.value <= 2.0
        controls.time_budget.value = 50.0  # over the service's cap
        seen = controls.submit("probe", lambda: controls.time_budget.value).result(timeout=10)
        assert seen == 2.0
        assert controls.plan_request()["allowed_planning_time"] == 2.0
        t0 = time.monotonic()

        def endless() -> float:  # a job that only the service's max_job_time stops: it polls the flag that the
            while time.monotonic() - t0 < 30:  # viewer's planner, servo and mission poll (the Stop button's)
                if controls.stop_requested:
                    return time.monotonic() - t0
                time.sleep(0.01)
            return -1.0

        took = controls.submit("endless", endless).result(timeout=40)
        assert took > 0  # stopped (-1 = ran its 30 s without a stop request)
