"""API key on: every route but /health needs ``Authorization: Bearer <key>`` (real uvicorn process)."""

from __future__ import annotations

import re

import pytest

from tests.service.conftest import Server

KEY = "s3cret-key-for-tests"


@pytest.fixture(scope="module")
def auth_server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("auth"), workers=1, env={"SERVOPLAN_API_KEY": KEY}).start()
    yield srv
    srv.stop()


def _routes(spec: dict) -> list[tuple[str, str]]:
    out = []
    for path, ops in spec["paths"].items():
        concrete = re.sub(r"\{[^}]+\}", "0123456789abcdef0123456789abcdef", path)
        out += [(method.upper(), concrete) for method in ops]
    return out


def test_every_route_but_health_needs_the_key(auth_server):
    with auth_server.client() as c:
        assert c.get("/health").status_code == 200
        assert c.get("/health").json()["auth"] is True
        spec = c.get("/openapi.json").json()
        routes = _routes(spec)
        assert len(routes) >= 20
        for method, path in routes:
            if path == "/health":
                continue
            for headers in ({}, {"Authorization": "Bearer wrong-key-xxxxxxx"}, {"Authorization": f"Basic {KEY}"},
                            {"Authorization": f"Bearer {KEY}x"}):
                r = c.request(method, path, headers=headers, json={} if method in ("POST", "PUT") else None)
                assert r.status_code == 401, (method, path, headers, r.status_code)
                assert r.headers["www-authenticate"] == "Bearer"
                assert r.json()["status"] == "UNAUTHORIZED"


def test_the_right_key_opens_every_route(auth_server):
    good = {"Authorization": f"Bearer {KEY}"}
    with auth_server.client(headers=good) as c:
        assert c.get("/robots").status_code == 200
        sid = c.post("/scenes", json={"name": "auth-scene", "scene": {}}).json()["id"]
        assert c.get(f"/scenes/{sid}").status_code == 200
        assert c.get("/scenes/unknown").status_code == 404
        acc = c.post("/jobs/sleep", json={"seconds": 0.05, "steps": 1})
        assert acc.status_code == 202
        assert c.get(acc.json()["url"]).status_code == 200
        assert c.get("/missions").status_code == 200
        assert c.get("/viewer", follow_redirects=False).status_code == 404


def test_auth_off_needs_no_key(client):
    assert client.get("/robots").status_code == 200
    assert client.get("/robots", headers={"Authorization": "Bearer anything"}).status_code == 200
