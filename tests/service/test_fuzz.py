"""Property-based conformance of the published OpenAPI document (schemathesis + hypothesis) against the real
uvicorn process: no 5xx, and every answer's status code, content type, headers and body as documented, for
valid (positive) and invalid (negative) generated requests; plus the error answers a generator does not reach
(unparsable JSON, overlong path parameters, a request without a robot)."""

from __future__ import annotations

import json

import httpx
import jsonschema_rs
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode
from schemathesis import checks as sc
from schemathesis.specs.openapi import checks as oc

from servoplan.service.app import create_app
from servoplan.service.settings import Settings
from tests.support.jobs import PLUGIN as SLEEP_PLUGIN

#: the checks that define "no 5xx and no schema violations"
CHECKS = [sc.not_a_server_error, oc.status_code_conformance, oc.content_type_conformance,
          oc.response_schema_conformance, oc.response_headers_conformance]
#: examples per operation and mode (bounded: the whole fuzz stays around a minute on 2 loaded cores)
MAX_EXAMPLES = {GenerationMode.POSITIVE: 10, GenerationMode.NEGATIVE: 6}


def _spec() -> dict:
    # the same app the server runs (test jobs on), built without starting it: its OpenAPI document
    return create_app(Settings(job_plugins=SLEEP_PLUGIN)).openapi()


SPEC = _spec()
SCHEMA = schemathesis.openapi.from_dict(SPEC)
OPERATIONS = [r.ok() for r in SCHEMA.get_all_operations()]
# the SSE streams are exercised by test_routes (a fuzzed id is a 404 anyway); fuzz everything else
OPERATIONS = [op for op in OPERATIONS if not op.path.endswith("/events")]
#: negative cases need something to break: a parameter or a body
CASES = [(op, mode) for op in OPERATIONS for mode in MAX_EXAMPLES
         if mode == GenerationMode.POSITIVE or op.path_parameters or op.query or op.body]


def _error_validator() -> jsonschema_rs.Validator:
    error = {**SPEC["components"]["schemas"]["ErrorPublic"], "$defs": SPEC["components"]["schemas"]}
    text = json.dumps(error).replace("#/components/schemas/", "#/$defs/")
    return jsonschema_rs.validator_for(json.loads(text))


ERROR = _error_validator()


def _documented_error(method: str, path: str, code: int) -> None:
    resp = SPEC["paths"][path][method.lower()]["responses"]
    assert str(code) in resp, f"{method} {path}: {code} is not documented ({sorted(resp)})"
    assert resp[str(code)]["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/ErrorPublic"}


@pytest.fixture(scope="module", autouse=True)
def _cancel_fuzzed_jobs(client):
    """Fuzzed servo/mission bodies can be valid: stop those jobs so they do not load the rest of the suite."""
    yield
    for state in ("QUEUED", "RUNNING"):
        for job in client.get("/jobs", params={"state": state, "limit": 1000}).json()["data"]:
            client.delete(f"/jobs/{job['id']}")


def test_served_schema_is_the_fuzzed_one(client):
    assert client.get("/openapi.json").json() == json.loads(json.dumps(SPEC))


def test_every_error_is_documented_as_the_body_really_sent():
    text = json.dumps(SPEC)
    assert "HTTPValidationError" not in text and "#/components/schemas/ValidationError" not in text
    for path, item in SPEC["paths"].items():
        for method, op in item.items():
            for code in op["responses"]:
                if int(code) >= 400:
                    _documented_error(method, path, int(code))
            if path != "/health":
                _documented_error(method, path, 401)


@pytest.mark.parametrize("operation, mode", CASES,
                         ids=[f"{op.method.upper()} {op.path} {mode.value}" for op, mode in CASES])
def test_openapi_fuzz(operation, mode, server):
    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(max_examples=MAX_EXAMPLES[mode], deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    def run(case):
        case.call_and_validate(base_url=server.url, checks=CHECKS, timeout=30)

    run()


BODY_ROUTES = [(m.upper(), p) for p, item in SPEC["paths"].items() for m, op in item.items() if "requestBody" in op]


def _body_url(client: httpx.Client, path: str) -> str:
    if "{scene_id}" not in path:
        return path
    made = client.post("/scenes", json={"name": "fuzz-body", "scene": {}})
    sid = made.json()["id"] if made.status_code == 201 else client.get("/scenes").json()["data"][0]["id"]
    return path.replace("{scene_id}", sid)


@pytest.mark.parametrize("method, path", BODY_ROUTES, ids=[f"{m} {p}" for m, p in BODY_ROUTES])
def test_unparsable_bodies_are_documented_errors(client, method, path):
    url = _body_url(client, path)
    headers = {"Content-Type": "application/json"}
    r = client.request(method, url, content=b'{"name": "\xff\xfe"}', headers=headers)  # not UTF-8: not JSON text
    assert r.status_code == 400, r.text
    _documented_error(method, path, 400)
    assert ERROR.is_valid(r.json()) and r.json()["status"] == "BAD_REQUEST" and r.json()["field"] == "body"
    r = client.request(method, url, content=b'{"robot": "hp20d", ', headers=headers)  # truncated JSON
    assert r.status_code == 422, r.text
    _documented_error(method, path, 422)
    assert ERROR.is_valid(r.json()) and r.json()["field"] == "body"


PARAM_ROUTES = [(m.upper(), p) for p, item in SPEC["paths"].items() for m, op in item.items()
                if any(par["in"] == "path" for par in op.get("parameters", []))]


@pytest.mark.parametrize("method, path", PARAM_ROUTES, ids=[f"{m} {p}" for m, p in PARAM_ROUTES])
def test_overlong_path_parameter_is_a_documented_422(client, method, path):
    url = (path.replace("{name}", "r" * 65).replace("{scene_id}", "s" * 65).replace("{job_id}", "j" * 65)
           .replace("{path}", "p" * 513))
    kw = {"json": {"name": "x"}} if method == "PUT" else {}
    r = client.request(method, url, **kw)
    assert r.status_code == 422, r.text
    _documented_error(method, path, 422)
    assert ERROR.is_valid(r.json()) and r.json()["field"] in ("name", "scene_id", "job_id", "path")


TARGET = {"size": [0.3, 0.2, 0.12], "pose": {"xyz": [1.1, 0.0, 0.06], "rpy": [0, 0, 0.3]}}


@pytest.mark.parametrize("path, body", [
    ("/plan", {"start": [0] * 6, "goal": [0.1] * 6}),
    ("/servo", {"scene": {"target": TARGET}, "start": [0.1, 0.3, -0.2, 0.0, -1.2, 0.0]}),
    ("/missions", {"scene": {"target": TARGET}, "start": [0.1, 0.3, -0.2, 0.0, -1.2, 0.0]}),
])
def test_a_request_without_robot_is_refused_naming_it(client: httpx.Client, path, body):
    r = client.post(path, json=body)
    assert r.status_code == 422, r.text
    assert r.json()["status"] == "INVALID_REQUEST" and r.json()["field"] == "robot"
    assert ERROR.is_valid(r.json())
