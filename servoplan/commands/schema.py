"""``servoplan schema DOCUMENT``: print the JSON Schema of a contract document, generated from its model."""

from __future__ import annotations

import argparse
import json
import sys

from servoplan.contract.errors import EXIT_OK

NAME = "schema"
HELP = "print the JSON Schema of a document: problem, result, scene, servo, servo_result, mission, mission_result"
EPILOG = """examples:
  servoplan schema problem > problem.schema.json
  servoplan schema result
  servoplan schema planner_options      the Lazy PRM's options (the problem's planner_options for lazyprm)

The schemas are generated from the models that validate every request (docs/contract.md describes each field).
"""

#: documents beyond the contract package's own
EXTRA = ("planner_options",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``DOCUMENT``."""
    from servoplan.contract import DOCUMENTS

    parser.add_argument("document", metavar="DOCUMENT", choices=[*DOCUMENTS, *EXTRA],
                        help=", ".join([*DOCUMENTS, *EXTRA]))


def schema_of(document: str) -> dict:
    """The JSON Schema of ``document`` (a name of ``servoplan.contract.DOCUMENTS`` or ``planner_options``)."""
    if document == "planner_options":
        from servoplan.planners.registry import options_schema

        schema = options_schema()
        schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
        schema["title"] = "LazyPRMOptions"
        return schema
    from servoplan.contract import json_schema

    return json_schema(document)


def run(args: argparse.Namespace) -> int:
    """Write the schema to stdout."""
    sys.stdout.write(json.dumps(schema_of(args.document), indent=2) + "\n")
    return EXIT_OK
