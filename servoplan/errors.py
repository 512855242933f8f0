"""One exception family for bad input and misuse, mapped to the contract's status names in one place."""

from __future__ import annotations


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


class GoalStateInvalid(InvalidRequest):
    """A joint goal outside the joint limits (a point2d goal outside the bounds): MoveIt's ``GOAL_STATE_INVALID``.

    Still a rejected request (exit code 2, HTTP 422, ``field`` names the joint, e.g. ``goal[5]``); only the
    status name is the contract's more specific one.
    """

    status = "GOAL_STATE_INVALID"


class InvalidRobot(ServoplanError):
    """An unknown robot name, or a URDF/SRDF that cannot be loaded."""

    status = "INVALID_ROBOT"


class NotFound(ServoplanError):
    """An id that the store does not hold."""

    status = "NOT_FOUND"
    http_status = 404


class Conflict(ServoplanError):
    """A request that conflicts with stored state (e.g. a duplicate scene name)."""

    status = "CONFLICT"
    http_status = 409


class Busy(ServoplanError):
    """The worker pool's queue is full."""

    status = "BUSY"
    http_status = 503


#: exit codes of the CLI per outcome (contract: 0 success, 1 planning failure, 2 bad request)
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_REQUEST = 2
