"""Property-based fuzzing of the published OpenAPI schema (schemathesis + hypothesis) against the real uvicorn
process: no 5xx, every status code documented, content types and response bodies matching the schema."""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import checks as sc
from schemathesis.specs.openapi import checks as oc

from servoplan.service.app import create_app
from servoplan.service.settings import Settings
from tests.service.conftest import HAVE_PLAN

#: the checks that define "no 5xx and no schema violations"
CHECKS = [sc.not_a_server_error, oc.status_code_conformance, oc.content_type_conformance,
          oc.response_schema_conformance, oc.response_headers_conformance]
#: examples per operation (bounded: the whole fuzz stays well under a minute)
MAX_EXAMPLES = 15


def _schema():
    # the same app the server runs (test jobs on), built without starting it: its OpenAPI document
    spec = create_app(Settings(test_jobs=True)).openapi()
    return schemathesis.openapi.from_dict(spec)


SCHEMA = _schema()
OPERATIONS = [r.ok() for r in SCHEMA.get_all_operations()]
# the SSE streams are exercised by test_routes (a fuzzed id is a 404 anyway); fuzz everything else
OPERATIONS = [op for op in OPERATIONS if not op.path.endswith("/events")]


@pytest.fixture(scope="module", autouse=True)
def _cancel_fuzzed_jobs(client):
    """Fuzzed servo/mission bodies can be valid: stop those jobs so they do not load the rest of the suite."""
    yield
    for state in ("QUEUED", "RUNNING"):
        for job in client.get("/jobs", params={"state": state, "limit": 1000}).json()["data"]:
            client.delete(f"/jobs/{job['id']}")


def test_served_schema_is_the_fuzzed_one(client):
    served = client.get("/openapi.json").json()
    assert set(served["paths"]) == set(SCHEMA.raw_schema["paths"])


@pytest.mark.parametrize("operation", OPERATIONS, ids=[f"{op.method.upper()} {op.path}" for op in OPERATIONS])
def test_openapi_fuzz(operation, server):
    if operation.path == "/plan" and not HAVE_PLAN:
        pytest.skip("servoplan.planners.api not there yet (POST /plan answers 501)")
    @given(case=operation.as_strategy())
    @settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    def run(case):
        case.call_and_validate(base_url=server.url, checks=CHECKS, timeout=30)

    run()
