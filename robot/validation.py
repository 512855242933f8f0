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


#: pydantic's names of union members in an error's ``loc`` (not field names)
_TYPE_TAGS = {"float", "int", "str", "bool", "list", "dict", "tuple", "none", "null"}


def _is_tag(part: Any) -> bool:
    """``True`` for a union-member tag in a pydantic ``loc`` (``constrained-float``, ``_AdaptiveSpec``, ...)."""
    if not isinstance(part, str) or not part:
        return False
    head = part.lstrip("_")[:1]
    return "-" in part or "[" in part or head.isupper() or part in _TYPE_TAGS


def _clean_loc(err: dict[str, Any]) -> tuple[Any, ...]:
    loc = tuple(err["loc"])
    keep_last = err.get("type") == "extra_forbidden"  # the last part is then the user's unknown key
    return tuple(p for i, p in enumerate(loc) if not _is_tag(p) or (keep_last and i == len(loc) - 1))


def parse(model: type[M], data: Any, prefix: str = "") -> M:
    """Validate ``data`` as ``model``; on failure raise ``InvalidRequest`` naming the first bad field.

    For a value that matches no member of a union (e.g. ``gain``: a number or ``{"adaptive": [...]}``), the
    member's tag is left out of the field name and the deepest member error is reported (``gain.adaptive``).
    """
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        err = errors[0]
        loc = _clean_loc(err)
        raw = tuple(err["loc"])
        tagged = [i for i, p in enumerate(raw) if _is_tag(p)]
        if tagged:  # a union: among its members' errors, the one that got furthest into the value
            base = _clean_loc({"loc": raw[: tagged[0]]})
            for other in errors[1:]:
                oloc = _clean_loc(other)
                if oloc[: len(base)] == base and len(oloc) > len(loc):
                    err, loc = other, oloc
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
