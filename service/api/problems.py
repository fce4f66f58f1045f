"""Problem details over HTTP: every exception a request raises answered as
``application/problem+json``, a complete ``Allow`` on 405, and the OpenAPI entries of problem
answers. The web framework's own exceptions (request validation, Starlette's 404/405/413 ...
with their headers kept) are mapped here (:func:`http_problem_for`); every other exception by
the service's one mapping, :func:`service.problems.problem_for`."""

from __future__ import annotations

import logging
import re
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DBAPIError, DisconnectionError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import Receive, Scope, Send

from driftloc.errors import DriftlocError
from service.errors import InvalidRequest, ServiceError
from service.problems import PROBLEM_MEDIA_TYPE, TYPE_PREFIX, Problem, problem_for

log = logging.getLogger(__name__)

#: problem types of the HTTP errors Starlette raises itself (routing, the body limit)
_HTTP_SLUGS = {
    400: "bad-request", 404: "not-found", 405: "method-not-allowed", 413: "body-too-large",
    415: "unsupported-media-type",
}


def http_problem_for(exc: BaseException, instance: str | None = None) -> tuple[Problem, dict[str, str]]:
    """:func:`~service.problems.problem_for` with the web framework's exceptions: a request
    validation error is an :class:`~service.errors.InvalidRequest`, Starlette's
    ``HTTPException`` the problem of its status (its headers kept)."""
    if isinstance(exc, RequestValidationError):
        return problem_for(InvalidRequest.from_errors(exc.errors()), instance)
    if isinstance(exc, StarletteHTTPException):
        phrase = HTTPStatus(exc.status_code).phrase
        detail = exc.detail if isinstance(exc.detail, str) and exc.detail != phrase else None
        slug = _HTTP_SLUGS.get(exc.status_code, f"http-{exc.status_code}")
        problem = Problem(type=TYPE_PREFIX + slug, title=phrase, status=exc.status_code, detail=detail,
                          instance=instance)
        return problem, dict(exc.headers or {})
    return problem_for(exc, instance)


def problem_response(exc: BaseException, instance: str | None = None) -> JSONResponse:
    """The problem+json answer to ``exc`` (a 500 of an unexpected exception is logged)."""
    problem, headers = http_problem_for(exc, instance)
    if problem.status >= 500 and not isinstance(exc, ServiceError):
        log.error("%s on %s", type(exc).__name__, instance, exc_info=exc)
    return JSONResponse(
        problem.model_dump(mode="json", exclude_none=True),
        status_code=problem.status,
        headers=headers,
        media_type=PROBLEM_MEDIA_TYPE,
    )


def declares_body(scope: Scope) -> bool:
    """The request announces a body (a ``Content-Length`` above 0, or a chunked one)."""
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            return value.strip() not in (b"", b"0")
        if name == b"transfer-encoding":
            return True
    return False


async def refuse(exc: BaseException, scope: Scope, receive: Receive, send: Send) -> None:
    """Answer a request with the problem of ``exc`` before its body is read (a middleware's
    401, 429, 413 or 503). A request that announced a body also gets ``Connection: close``: the
    server then closes the connection after the answer instead of receiving the unread body
    (up to ``DRIFTLOC_MAX_BODY_BYTES``, or without end when chunked) only to discard it."""
    response = problem_response(exc, scope.get("path"))
    if declares_body(scope):
        response.headers["Connection"] = "close"
    await response(scope, receive, send)


_METHODS = {"get", "put", "post", "delete", "patch", "head", "options", "trace"}


def _template_regex(template: str) -> re.Pattern[str]:
    parts = re.split(r"(\{[^/}]+\})", template)
    return re.compile("^" + "".join("[^/]+" if p.startswith("{") else re.escape(p)
                                    for p in parts) + "$")


def allowed_methods(app: FastAPI, path: str) -> list[str]:
    """Every method the app's documented operations accept on ``path`` (``HEAD`` with ``GET``).

    Starlette's own 405 names only the first route whose path matches, which is wrong when a
    path has one route per method (``GET`` and ``POST /models``). As in OpenAPI, a concrete path
    is matched before templated ones (``/models/rebuild`` is not ``/models/{model_id}``)."""
    table = getattr(app.state, "allow_table", None)
    if table is None:
        table = [
            (_template_regex(template), {m.upper() for m in ops if m in _METHODS}, "{" not in template)
            for template, ops in app.openapi().get("paths", {}).items()
        ]
        app.state.allow_table = table
    matching = [(methods, concrete) for pattern, methods, concrete in table if pattern.match(path)]
    if any(concrete for _, concrete in matching):
        matching = [(methods, True) for methods, concrete in matching if concrete]
    found: set[str] = set().union(*(methods for methods, _ in matching))
    if "GET" in found:
        found.add("HEAD")
    return sorted(found)


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    response = problem_response(exc, request.url.path)
    if response.status_code == 405 and (allow := allowed_methods(request.app, request.url.path)):
        response.headers["Allow"] = ", ".join(allow)
    return response


def install(app: FastAPI) -> None:
    """Map every exception raised while handling a request to problem+json."""
    for cls in (ServiceError, RequestValidationError, StarletteHTTPException, DriftlocError,
                DBAPIError, DisconnectionError, PoolTimeoutError, Exception):
        app.add_exception_handler(cls, _handle)


PROBLEM_REF = {"$ref": "#/components/schemas/Problem"}


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries documenting problem+json answers with these statuses."""
    return {
        s: {
            "description": HTTPStatus(s).phrase + " (problem details)",
            "content": {PROBLEM_MEDIA_TYPE: {"schema": PROBLEM_REF}},
        }
        for s in statuses
    }
