"""Every error servoplan raises on purpose, and the one table that maps them to status names, HTTP codes and
CLI exit codes.

An error carries ``status`` (the contract's name, e.g. ``INVALID_REQUEST``), ``http_status`` (what the service
answers) and, for bad input, ``field`` (the offending field's path, e.g. ``scene.obstacles[2].size``).
"""

from __future__ import annotations

from typing import Any


class ServoplanError(Exception):
    """Base class of every error servoplan raises on purpose."""

    status = "INVALID_REQUEST"
    http_status = 422

    def __init__(self, message: str, field: str | None = None) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}" if field else message)


class InvalidRequest(ServoplanError):
    """A request, problem file or option is malformed; ``field`` names the offending field."""


class NotImplementedField(InvalidRequest):
    """A field the contract defines but this build does not act on yet (``INVALID_REQUEST`` naming it)."""

    def __init__(self, field: str, what: str = "") -> None:
        super().__init__(f"not implemented yet{': ' + what if what else ''} (omit the field)", field=field)


class GoalStateInvalid(InvalidRequest):
    """A joint goal outside the joint limits (a point2d goal outside the bounds): MoveIt's ``GOAL_STATE_INVALID``.

    Still a rejected request (exit code 2, HTTP 422, ``field`` names the joint, e.g. ``goal[5]``); only the
    status name is the contract's more specific one.
    """

    status = "GOAL_STATE_INVALID"


class InvalidRobot(ServoplanError):
    """An unknown robot name, or a URDF/SRDF that cannot be loaded."""

    status = "INVALID_ROBOT"


class Unauthorized(ServoplanError):
    """Missing or wrong API key."""

    status = "UNAUTHORIZED"
    http_status = 401


class NotFound(ServoplanError):
    """An id that the store does not hold."""

    status = "NOT_FOUND"
    http_status = 404


class Conflict(ServoplanError):
    """A request that conflicts with stored state (e.g. a duplicate scene name)."""

    status = "CONFLICT"
    http_status = 409


class ClientGone(ServoplanError):
    """The client closed the connection before the answer (nginx's 499)."""

    status = "CLIENT_CLOSED_REQUEST"
    http_status = 499


class NotAvailable(ServoplanError):
    """A part of servoplan that this build does not have."""

    status = "NOT_AVAILABLE"
    http_status = 501


class Busy(ServoplanError):
    """The worker pool's queue is full."""

    status = "BUSY"
    http_status = 503


class RemoteError(ServoplanError):
    """An error a worker reported for a synchronous call, with its own status and HTTP code."""

    def __init__(self, error: dict[str, Any]) -> None:
        super().__init__(str(error.get("message") or ""), field=error.get("field"))
        self.status = str(error.get("status") or "INTERNAL")
        code = int(error.get("http_status") or 500)
        self.http_status = code if 400 <= code < 600 else 500


#: exit codes of the CLI per outcome (0 success, 1 planning/servo failure, 2 bad request)
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_REQUEST = 2

#: the one table: status name -> (HTTP code, meaning). Errors raised on purpose use the first column; plain
#: HTTP errors (unparsable JSON, unknown route, wrong method) are answered with the same body and these names.
ERROR_STATUSES: dict[str, tuple[int, str]] = {
    "BAD_REQUEST": (400, "the body is not parsable JSON"),
    "UNAUTHORIZED": (401, "API key missing or wrong"),
    "FORBIDDEN": (403, "forbidden"),
    "NOT_FOUND": (404, "unknown id, robot or route"),
    "METHOD_NOT_ALLOWED": (405, "the route does not take this method"),
    "CONFLICT": (409, "conflicts with stored state (duplicate name, finished job)"),
    "PAYLOAD_TOO_LARGE": (413, "request body over the service's limit"),
    "UNSUPPORTED_MEDIA_TYPE": (415, "the body is not JSON"),
    "INVALID_REQUEST": (422, "bad input; `field` names it"),
    "GOAL_STATE_INVALID": (422, "a joint goal outside the joint limits (point2d: outside the bounds)"),
    "INVALID_ROBOT": (422, "unknown robot name, or a URDF/SRDF that cannot be loaded"),
    "CLIENT_CLOSED_REQUEST": (499, "the client disconnected before the answer; the task was cancelled"),
    "INTERNAL": (500, "a bug: the service log has the request id"),
    "NOT_AVAILABLE": (501, "a part this build does not have"),
    "BUSY": (503, "worker queue full; retry after the Retry-After header's seconds"),
}
#: HTTP code -> the status name of plain HTTP errors
HTTP_NAMES: dict[int, str] = {
    400: "BAD_REQUEST", 401: "UNAUTHORIZED", 403: "FORBIDDEN", 404: "NOT_FOUND", 405: "METHOD_NOT_ALLOWED",
    409: "CONFLICT", 413: "PAYLOAD_TOO_LARGE", 415: "UNSUPPORTED_MEDIA_TYPE", 422: "INVALID_REQUEST",
    500: "INTERNAL", 503: "BUSY",
}


def exit_code(error: ServoplanError) -> int:
    """The CLI exit code of an error: 2 for a rejected request (every 4xx), 1 otherwise."""
    return EXIT_BAD_REQUEST if 400 <= error.http_status < 500 else EXIT_FAILED
