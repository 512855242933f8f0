"""Vector checks of the robot layer; the pydantic error translation lives in ``servoplan.contract.validation``."""

from __future__ import annotations

from typing import Any

import numpy as np

from servoplan.contract.errors import InvalidRequest
from servoplan.contract.validation import field_path, parse

__all__ = ["as_vector", "field_path", "parse"]


def as_vector(value: Any, n: int | None, field: str) -> np.ndarray:
    """A finite float vector of length ``n`` (any length if ``None``), or ``InvalidRequest`` naming ``field``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidRequest("expected a list of numbers", field=field) from None
    if arr.ndim != 1:
        raise InvalidRequest(f"expected a flat list of numbers, got shape {arr.shape}", field=field)
    if n is not None and arr.shape[0] != n:
        raise InvalidRequest(f"expected {n} values, got {arr.shape[0]}", field=field)
    if not np.all(np.isfinite(arr)):
        raise InvalidRequest("values must be finite (no NaN or Inf)", field=field)
    return arr
