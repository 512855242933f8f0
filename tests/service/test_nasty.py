"""A hand list of nasty inputs, each answered 4xx (422 names the field), never 5xx, never a traceback."""

from __future__ import annotations

import json

import pytest

OB = {"name": "b", "shape": "box", "size": [0.1, 0.1, 0.1], "pose": {"xyz": [1, 0, 0]}}
PROBLEM = {"robot": "hp20d", "scene": {"obstacles": [OB]}, "start": [0] * 6, "goal": [0.1] * 6}
SERVO_NO_CAP = {"robot": "hp20d", "start": [0.1, 0.3, -0.2, 0.0, -1.2, 0.0],
                "scene": {"target": {"size": [0.3, 0.2, 0.12], "pose": {"xyz": [1.1, 0.0, 0.06]}}}}


def raw(client, method, path, text, ctype="application/json"):
    return client.request(method, path, content=text.encode() if isinstance(text, str) else text,
                          headers={"content-type": ctype})


CASES = [
    # (name, method, path, body (dict -> json, str/bytes -> raw), expected status, expected field or None)
    ("huge joint array", "POST", "/plan", {**PROBLEM, "start": [0.0] * 30_000}, 422, "start"),
    ("huge obstacle list", "POST", "/scenes", {"name": "huge", "scene": {"obstacles": [
        {**OB, "name": f"o{i}"} for i in range(2500)]}}, 422, "scene.obstacles"),
    ("NaN in start", "POST", "/plan", '{"robot": "hp20d", "start": [NaN, 0, 0, 0, 0, 0], "goal": [0,0,0,0,0,0]}',
     422, "start[0]"),
    ("Infinity in a size", "POST", "/scenes",
     '{"name": "inf", "scene": {"obstacles": [{"name": "b", "shape": "box", "size": [Infinity, 1, 1]}]}}',
     422, "scene.obstacles[0].size[0]"),
    ("-Infinity planning time", "POST", "/plan", json.dumps({**PROBLEM})[:-1] + ', "allowed_planning_time": -Infinity}',
     422, "allowed_planning_time"),
    ("1e400 overflows to inf", "POST", "/ik", '{"target": {"xyz": [1e400, 0, 0]}}', 422, "target.xyz[0]"),
    ("deep JSON", "POST", "/plan", "[" * 50_000 + "]" * 50_000, 400, "body"),
    ("deep JSON object in scene", "POST", "/scenes", '{"name": "deep", "scene": ' + '{"a":' * 3000 + "1"
     + "}" * 3000 + "}", 400, "body"),
    # unknown keys go on to the planner's own validation (501 while this build has no planner)
    ("moderately deep extra key", "POST", "/plan", {**PROBLEM, "extra": json.loads("[" * 200 + "]" * 200)},
     422, "extra"),
    ("wrong type: start is a string", "POST", "/plan", {**PROBLEM, "start": "zeros"}, 422, "start"),
    ("wrong type: body is a list", "POST", "/plan", [1, 2, 3], 422, "body"),
    ("wrong type: seed is a float", "POST", "/ik", {"target": {"xyz": [1, 0, 1]}, "seed": 1.5}, 422, "seed"),
    ("wrong type: bool for joints", "POST", "/plan", {**PROBLEM, "goal": True}, 422, "goal"),
    ("negative seed", "POST", "/ik", {"target": {"xyz": [1, 0, 1]}, "seed": -1}, 422, "seed"),
    ("huge seed", "POST", "/ik", {"target": {"xyz": [1, 0, 1]}, "seed": 10**40}, 422, "seed"),
    ("not JSON", "POST", "/scenes", "{not json", 422, "body"),
    ("empty body", "POST", "/scenes", "", 422, "body"),
    ("form content type", "POST", "/scenes", ("name=x", "application/x-www-form-urlencoded"), 422, "body"),
    ("unicode scene name", "POST", "/scenes", {"name": "szeneé🤖", "scene": {}}, 422, "name"),
    ("RTL/zero-width name", "POST", "/scenes", {"name": "a\u200b\u202eb", "scene": {}}, 422, "name"),
    ("path traversal name", "POST", "/scenes", {"name": "../../etc/passwd", "scene": {}}, 422, "name"),
    ("dot name", "POST", "/scenes", {"name": "..", "scene": {}}, 422, "name"),
    ("slash name", "POST", "/scenes", {"name": "a/b", "scene": {}}, 422, "name"),
    ("NUL in name", "POST", "/scenes", {"name": "a\u0000b", "scene": {}}, 422, "name"),
    ("overlong name", "POST", "/scenes", {"name": "a" * 65, "scene": {}}, 422, "name"),
    ("unicode obstacle name is fine but duplicate is not", "POST", "/scenes", {"name": "dup", "scene": {
        "obstacles": [{**OB, "name": "é"}, {**OB, "name": "é"}]}}, 422, "scene.obstacles"),
    ("unknown key in scene", "POST", "/scenes", {"name": "uk", "scene": {"obstacle": []}}, 422, "scene.obstacle"),
    ("path traversal robot", "GET", "/robots/..%2F..%2Fetc%2Fpasswd", None, 404, None),
    ("path traversal robot urdf", "GET", "/robots/..%2Fhp20d/urdf", None, 404, None),
    ("path traversal scene id", "GET", "/scenes/..%2F..%2Fetc%2Fpasswd", None, 404, None),
    ("traversal robot file", "POST", "/plan", {**PROBLEM, "robot": {"urdf": "../../../../etc/passwd"}}, 422, "robot"),
    ("overlong id", "GET", "/scenes/" + "a" * 200, None, 422, "scene_id"),
    ("unknown planner", "POST", "/plan", {**PROBLEM, "planner": "../rm -rf"}, 422, "planner"),
    ("planning time over the cap", "POST", "/plan", {**PROBLEM, "allowed_planning_time": 1e9}, 422,
     "allowed_planning_time"),
    ("servo iterations over the cap", "POST", "/servo", {**SERVO_NO_CAP, "max_iterations": 10**12}, 422,
     "max_iterations"),
    ("servo iterations over the service's cap", "POST", "/servo", {**SERVO_NO_CAP, "max_iterations": 10**5}, 422,
     "max_iterations"),
    ("bad state filter", "GET", "/jobs?state=EXPLODED", None, 422, "state"),
    ("negative offset", "GET", "/scenes?offset=-1", None, 422, "offset"),
    ("sleep job with NaN seconds", "POST", "/jobs/sleep", '{"seconds": NaN}', 422, "seconds"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_nasty_input_is_a_4xx(client, case):
    _, method, path, body, status, field = case
    if body is None:
        r = client.request(method, path)
    elif isinstance(body, tuple):
        r = raw(client, method, path, body[0], body[1])
    elif isinstance(body, str | bytes):
        r = raw(client, method, path, body)
    else:
        r = client.request(method, path, json=body)
    assert r.status_code == status, (r.status_code, r.text[:300])
    err = r.json()
    assert set(err) >= {"status", "message", "field"} and "Traceback" not in r.text
    if field is not None:
        assert err["field"] == field, err
    if status == 422:
        assert err["field"], err
    assert r.status_code < 500 or status == 501


def test_body_over_the_limit_is_413(client):
    r = client.post("/scenes", content=b'{"name": "x", "scene": {"obstacles": [' + b" " * (300 * 1024) + b"]}}",
                    headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.json()["field"] == "body"


def test_chunked_body_over_the_limit_is_413(client):
    def chunks():
        yield b'{"name": "x", "scene": {"obstacles": ['
        for _ in range(40):
            yield b" " * 8192
        yield b"]}}"

    r = client.post("/scenes", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413


def test_service_still_healthy_after_the_nasty_list(client):
    assert client.get("/health").json()["pool"]["alive"] == 2
