"""Planner names -> factories: our Lazy PRM (and its plain Bohlin-Kavraki baseline) and OMPL's geometric planners.

Every factory takes the same ``SpaceInformation`` (from ``ompl_bridge.make_context``), so all planners use the
same validity checker and the same max-norm motion validator. Names are OMPL's class names in lower case.

OMPL's PRM and PRMstar grow their roadmap in a second thread; a termination condition built from a Python
callable deadlocks them in this wheel (seen with an always-true lambda), so ``PlannerInfo.python_ptc`` is
``False`` for them and callers must pass a C++ timed condition (``ob.timedPlannerTerminationCondition``).
FMT and BFMT answer a second ``solve`` without ``clear()`` with INVALID_START (they are single-shot);
``plan()`` builds a fresh OMPL planner per query anyway.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from pydantic import ConfigDict, TypeAdapter

from servoplan.contract.errors import InvalidRequest
from servoplan.contract.validation import parse_with
from servoplan.planners.lazy_prm import LazyPRM, LazyPRMOptions

#: the Bohlin-Kavraki baseline: one fixed step (min_step = certify_step = 0.01, the contract's resolution), no
#: variable step, no vertex seeds, no final recheck (redundant at one fixed step), no shortcut before certification
PLAIN = {"variable_step": False, "final_min_step_check": False, "vertex_seeds": False, "shortcut": False,
         "swept_certify": False, "exact_neighbourhood": 0, "node_neighbourhood": 0, "min_step": 0.01,
         "certify_step": 0.01}


@dataclass(frozen=True)
class PlannerInfo:
    """What callers need to know about a registered planner."""

    name: str
    ompl_class: str
    lazy: bool  # ours (a ``LazyPRM``): multi-query, numpy fast path, options = ``LazyPRMOptions``
    python_ptc: bool  # a termination condition from a Python callable is safe (not multi-threaded)
    optimizing: bool  # uses the whole time budget to improve the path


def _ompl(cls_name: str, optimizing: bool = False, python_ptc: bool = True) -> PlannerInfo:
    return PlannerInfo(cls_name.lower(), cls_name, False, python_ptc, optimizing)


_TABLE: dict[str, PlannerInfo] = {
    "lazyprm": PlannerInfo("lazyprm", "LazyPRM", True, True, False),
    "lazyprm_plain": PlannerInfo("lazyprm_plain", "LazyPRM", True, True, False),
}
for _cls, _opt, _py in [
    ("RRTConnect", False, True), ("RRT", False, True), ("PRM", False, False), ("PRMstar", True, False),
    ("RRTstar", True, True), ("InformedRRTstar", True, True), ("SORRTstar", True, True),
    ("BITstar", True, True), ("FMT", False, True), ("BFMT", False, True), ("KPIECE1", False, True),
    ("BKPIECE1", False, True), ("LBKPIECE1", False, True),
]:  # AORRTC is in the wheel but segfaulted on solve -> clear -> solve here, so it is not registered
    if hasattr(og, _cls):  # only what this OMPL wheel has
        _TABLE[_cls.lower()] = _ompl(_cls, _opt, _py)


def available() -> list[str]:
    """Every registered planner name (``lazyprm`` first)."""
    return list(_TABLE)


def info(name: str) -> PlannerInfo:
    """The registry entry of ``name``, or ``InvalidRequest(field="planner")``."""
    if not isinstance(name, str) or name.lower() not in _TABLE:
        raise InvalidRequest(f"unknown planner '{name}' (known: {', '.join(_TABLE)})", field="planner")
    return _TABLE[name.lower()]


#: the one validator of the Lazy PRM's options: the dataclass's fields give names, types and defaults (strict JSON
#: types: no "1" for 1, no 1 for true; unknown keys refused), its ``__post_init__`` the ranges
LazyPRMOptions.__pydantic_config__ = ConfigDict(extra="forbid", strict=True)  # type: ignore[attr-defined]


@functools.cache
def options_adapter() -> TypeAdapter[LazyPRMOptions]:
    """The options' pydantic validator, built on first use (its schema costs ~40 ms: a plan with the default options
    never needs it)."""
    return TypeAdapter(LazyPRMOptions)


def options_schema() -> dict[str, Any]:
    """The JSON Schema of the Lazy PRM's ``planner_options``."""
    return options_adapter().json_schema()


def parse_lazy_options(data: Any, prefix: str = "planner_options") -> LazyPRMOptions:
    """``LazyPRMOptions`` from a JSON object; a bad value raises ``InvalidRequest`` naming ``<prefix>.<field>``."""
    if data is None or (isinstance(data, dict) and not data):
        return LazyPRMOptions()
    if not isinstance(data, dict):
        raise InvalidRequest("expected an object", field=prefix)
    known = {f.name for f in dataclasses.fields(LazyPRMOptions)}
    for key in data:
        if key not in known:
            raise InvalidRequest(f"unknown option (known: {', '.join(sorted(known))})", field=f"{prefix}.{key}")
    try:
        text = json.dumps(data, allow_nan=False)
    except (TypeError, ValueError):
        raise InvalidRequest("values must be finite JSON numbers, strings, booleans or lists", field=prefix) from None
    return parse_with(options_adapter(), text, prefix, json=True)  # JSON mode: a list is a tuple's JSON form


def lazy_options(name: str, options: Any = None) -> LazyPRMOptions:
    """The ``LazyPRMOptions`` of a lazy planner name from ``None``, a dict (JSON) or an options object.

    A JSON object of plain values is parsed once (the options are frozen; a service sees the same few objects
    again and again); the key holds each value's type, so ``1`` and ``true`` or ``1.0`` stay distinct.
    """
    base = dict(PLAIN) if info(name).name == "lazyprm_plain" else {}
    if isinstance(options, LazyPRMOptions):
        return dataclasses.replace(options, **base) if base else options
    if options is not None and not isinstance(options, dict):
        raise InvalidRequest("expected an object", field="planner_options")
    data = dict(options or {})
    try:
        key = tuple(sorted((k, type(v), v) for k, v in data.items()))
        hash(key)
    except TypeError:  # a list value (joint_weights) or a non-string key: parsed (and rejected) as usual
        return parse_lazy_options({**base, **data})
    return _parsed_options(bool(base), key)


@functools.lru_cache(maxsize=256)
def _parsed_options(plain: bool, key: tuple[tuple[str, type, Any], ...]) -> LazyPRMOptions:
    base = dict(PLAIN) if plain else {}
    return parse_lazy_options({**base, **{k: v for k, _, v in key}})


def make_planner(name: str, si: ob.SpaceInformation, options: Any = None,
                 rng: np.random.Generator | None = None) -> ob.Planner:
    """A planner by registry name on ``si``.

    Parameters
    ----------
    name : a name from ``available()`` (case-insensitive).
    si : the ``SpaceInformation`` every planner shares (from ``ompl_bridge.make_context``).
    options : for ``lazyprm``/``lazyprm_plain``: ``LazyPRMOptions`` or a dict of its fields; for OMPL planners:
        a dict of OMPL parameter names -> values (e.g. ``{"range": 0.5}``), set through ``params()``.
    rng : the Lazy PRM's random generator (OMPL planners use OMPL's own RNG).
    """
    entry = info(name)
    if entry.lazy:
        return LazyPRM(si, lazy_options(entry.name, options), rng=rng,
                       name="LazyPRMplain" if entry.name == "lazyprm_plain" else "LazyPRM")
    factory: Callable[[ob.SpaceInformation], ob.Planner] = getattr(og, entry.ompl_class)
    planner = factory(si)
    if options:
        if not isinstance(options, dict):
            raise InvalidRequest("expected an object of OMPL parameter names", field="planner_options")
        for key, value in options.items():
            # OMPL parameter name -> its setter: range -> setRange, goal_bias -> setGoalBias (the wheel's
            # ``params()`` cannot be converted to Python)
            setter = getattr(planner, "set" + "".join(p[:1].upper() + p[1:] for p in str(key).split("_")), None)
            if setter is None:
                raise InvalidRequest(f"not a parameter of {entry.ompl_class}", field=f"planner_options.{key}")
            try:
                setter(value)
            except (TypeError, ValueError) as exc:
                raise InvalidRequest(f"bad value: {exc}", field=f"planner_options.{key}") from None
    return planner
