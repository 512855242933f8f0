"""The contract the outside world relies on: one pydantic model per JSON document, and every error class.

``problem`` (``PlanProblem``, ``PlanResultModel``), ``scene`` (``Scene`` and its parts), ``servo``
(``ServoSpec``, ``ServoResultModel``), ``mission`` (``MissionSpec``, ``MissionResultModel``), ``errors`` (the
error classes and their status/HTTP/exit-code table). This package imports nothing else of servoplan: the CLI,
the service and the planners all validate through it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the package is imported for its errors by every command, pydantic only when a model is used
    from pydantic import BaseModel

#: ``servoplan schema NAME`` -> the model of that document
DOCUMENTS = ("problem", "result", "scene", "servo", "servo_result", "mission", "mission_result")


def model_of(name: str) -> type[BaseModel]:
    """The model of a document name from ``DOCUMENTS``."""
    from .mission import MissionResultModel, MissionSpec
    from .problem import PlanProblem, PlanResultModel
    from .scene import Scene
    from .servo import ServoResultModel, ServoSpec

    table: dict[str, type[BaseModel]] = {
        "problem": PlanProblem, "result": PlanResultModel, "scene": Scene, "servo": ServoSpec,
        "servo_result": ServoResultModel, "mission": MissionSpec, "mission_result": MissionResultModel,
    }
    return table[name]


def json_schema(name: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a document, as validated input (``mode="validation"``)."""
    model = model_of(name)
    schema = model.model_json_schema(mode="validation")
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema.setdefault("title", model.__name__)
    return schema
