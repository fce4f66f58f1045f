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

from driftloc.log import CompassLog
from service.api.deps import route_policies
from service.api.problems import problem_responses
from service.problems import Problem
from service.storage.tables import KeyRole

SPEC_PATH = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"


def build_openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's document plus the schemas referenced by hand: the problem details every
    error response uses and the compass log body read by the upload endpoint."""
    spec = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    _, extra = models_json_schema(
        [(Problem, "serialization"), (CompassLog, "validation")],
        ref_template="#/components/schemas/{model}",
    )
    schemas = spec.setdefault("components", {}).setdefault("schemas", {})
    schemas.update(extra["$defs"])
    _document_access(app, spec)
    return spec


def _document_access(app: FastAPI, spec: dict[str, Any]) -> None:
    """Each operation that takes an API key names its roles (``x-roles`` and a line of its
    description) and may answer 401 (no or bad key) and 403 (wrong role, another drifter)."""
    auth = problem_responses(401, 403)
    auth[401]["headers"] = {"WWW-Authenticate": {"schema": {"type": "string"}}}
    for policy in route_policies(app):
        if policy.roles is None:
            continue
        names = [r.value for r in KeyRole if r in policy.roles]
        own = " (a drifter key for its own drifter only)" if KeyRole.drifter in policy.roles else ""
        for method in policy.methods:
            op = spec["paths"].get(policy.path, {}).get(method.lower())
            if op is None:
                continue
            op["x-roles"] = names
            op["description"] = f"{op.get('description', '')}\n\nAPI key roles: {', '.join(names)}{own}.".lstrip()
            responses = op.setdefault("responses", {})
            for status, response in auth.items():
                responses.setdefault(str(status), response)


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
