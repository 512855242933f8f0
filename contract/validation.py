"""Pydantic validation failures as ``InvalidRequest`` errors that name the field (``scene.obstacles[2].size``)."""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel, TypeAdapter, ValidationError

from .errors import InvalidRequest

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
    """``True`` for a union-member tag in a pydantic ``loc`` (``constrained-float``, ``AdaptiveGainSpec``, ...)."""
    if not isinstance(part, str) or not part:
        return False
    head = part.lstrip("_")[:1]
    return "-" in part or "[" in part or head.isupper() or part in _TYPE_TAGS


def _clean_loc(err: dict[str, Any]) -> tuple[Any, ...]:
    loc = tuple(err["loc"])
    keep_last = err.get("type") == "extra_forbidden"  # the last part is then the user's unknown key
    return tuple(p for i, p in enumerate(loc) if not _is_tag(p) or (keep_last and i == len(loc) - 1))


def first_error(exc: ValidationError, prefix: str = "") -> InvalidRequest:
    """The ``InvalidRequest`` for the first error of ``exc`` (for a union: the member error that got furthest)."""
    err, loc = best_error(exc.errors())
    return InvalidRequest(str(err["msg"]), field=field_path(loc, prefix))


def best_error(errors: list[Any]) -> tuple[Any, tuple[Any, ...]]:
    """The error to report among pydantic's ``errors`` (dicts with ``loc``, ``msg``, ``type``) and its location
    without union-member tags: the first one, or for a union the member error that got furthest."""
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
    return err, loc


def parse(model: type[M], data: Any, prefix: str = "") -> M:
    """Validate ``data`` as ``model``; on failure raise ``InvalidRequest`` naming the first bad field.

    For a value that matches no member of a union (e.g. ``gain``: a number or ``{"adaptive": [...]}``), the
    member's tag is left out of the field name and the deepest member error is reported (``gain.adaptive``).
    """
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise first_error(exc, prefix) from None


def parse_with(adapter: TypeAdapter[Any], data: Any, prefix: str = "", json: bool = False) -> Any:
    """``parse`` through a ``TypeAdapter`` (``json=True``: ``data`` is JSON text, validated in JSON mode)."""
    try:
        return adapter.validate_json(data) if json else adapter.validate_python(data)
    except ValidationError as exc:
        raise first_error(exc, prefix) from None
