"""The OpenAPI document: generated from the app, committed as ``openapi/openapi.json``.

``driftloc-service openapi`` rewrites the committed file; ``driftloc-service openapi --check``
(and a test) fail when it is stale.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic.json_schema import models_json_schema

from driftloc.compass import SYMBOLS
from driftloc.log import CompassLog
from service.errors import Problem

SPEC_PATH = Path(__file__).resolve().parent.parent / "openapi" / "openapi.json"


def build_openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's document plus the schemas referenced by hand: the problem details every
    error response uses and the compass log body read by the upload endpoint."""
    spec = get_openapi(
        title=app.title, version=app.version, description=app.description, routes=app.routes
    )
    _, extra = models_json_schema(
        [(Problem, "serialization"), (CompassLog, "validation")],
        ref_template="#/components/schemas/{model}",
    )
    schemas = spec.setdefault("components", {}).setdefault("schemas", {})
    schemas.update(extra["$defs"])
    schemas["CompassLog"]["properties"]["compass"] = compass_schema()
    return spec


def _any_case(word: str) -> str:
    return "".join(f"[{c.upper()}{c.lower()}]" for c in word)


def compass_schema() -> dict[str, Any]:
    """What the log parser accepts for ``compass`` (a non-empty list of symbols, any case,
    blanks around them allowed, or one whitespace-separated string of them), which pydantic's
    own schema of the field (``array of string``) does not say."""
    symbol = "(?:" + "|".join(_any_case(s) for s in sorted(SYMBOLS, key=len, reverse=True)) + ")"
    return {
        "description": "direction of the move during each interval, one of "
        + ", ".join(SYMBOLS) + " (any case): a list, or one whitespace-separated string",
        "title": "Compass",
        "anyOf": [
            {"type": "array", "minItems": 1,
             "items": {"type": "string", "pattern": rf"^\s*{symbol}\s*$"}},
            {"type": "string", "pattern": rf"^\s*{symbol}(?:\s+{symbol})*\s*$"},
        ],
    }


def install_openapi(app: FastAPI) -> None:
    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = build_openapi(app)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def render(spec: dict[str, Any]) -> str:
    return json.dumps(spec, indent=2, ensure_ascii=False) + "\n"


def write_spec(app: FastAPI, path: Path = SPEC_PATH) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render(app.openapi()))
    return path


def is_current(app: FastAPI, path: Path = SPEC_PATH) -> bool:
    return path.is_file() and path.read_text() == render(app.openapi())
