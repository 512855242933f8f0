"""Turn pydantic validation failures into ``InvalidRequest`` errors that name the field."""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from servoplan.errors import InvalidRequest

M = TypeVar("M", bound=BaseModel)


def field_path(loc: tuple[Any, ...], prefix: str = "") -> str:
    """``("obstacles", 0, "size")`` -> ``"scene.obstacles[0].size"``."""
    out = prefix
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "body"


def parse(model: type[M], data: Any, prefix: str = "") -> M:
    """Validate ``data`` as ``model``; on failure raise ``InvalidRequest`` naming the first bad field."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        raise InvalidRequest(err["msg"], field=field_path(loc, prefix)) from None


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
