"""RFC 9457 problem details, and the ONE mapping of exceptions to them.

:func:`problem_for` turns the service's own :class:`~service.errors.ServiceError`\\ s, the
science core's :mod:`driftloc.errors` and database outages into a :class:`Problem`: the HTTP
API answers with it (:mod:`service.api.problems`, which adds the web framework's own
exceptions), the zenoh gateway sends it as its error reply, and the ingest pipeline stores it
with a log it could not localize.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.exc import DBAPIError, DisconnectionError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError

from driftloc.errors import DriftlocError, ImpossibleLogError, LogError, ModelError
from service.errors import ServiceError

PROBLEM_MEDIA_TYPE = "application/problem+json"
TYPE_PREFIX = "urn:driftloc:problem:"

Missing = Literal["region", "depth", "date"]


class FieldError(BaseModel):
    """One validation problem: where (``loc``), what (``msg``) and pydantic's error ``type``."""

    loc: list[str | int]
    msg: str
    type: str


class Problem(BaseModel):
    """RFC 9457 problem details, with the extensions this service uses."""

    model_config = ConfigDict(extra="allow")

    type: str = Field("about:blank", description="URI identifying the problem type")
    title: str
    status: int = Field(ge=100, le=599)
    detail: str | None = None
    instance: str | None = Field(None, description="request path the problem occurred on")
    errors: list[FieldError] | None = Field(None, description="validation errors, one per field")
    missing: list[Missing] | None = Field(
        None, description="what no registered model offers for a log: region, depth or date"
    )
    log_url: str | None = Field(None, description="where the stored log can be read")
    rejected_url: str | None = Field(
        None, description="where the refused upload is kept (GET it with an operator key)"
    )
    step: int | None = Field(None, description="first compass reading no state can explain")


class StoredProblem(ServiceError):
    """Replays a problem stored with a log (an idempotent re-upload gets the same answer)."""

    def __init__(self, problem: Mapping[str, Any]) -> None:
        self.problem = Problem.model_validate(problem)
        super().__init__(self.problem.detail or self.problem.title)


#: other exception classes -> (status, slug, title); looked up along the MRO
_TABLE: dict[type[BaseException], tuple[int, str, str]] = {
    ImpossibleLogError: (422, "impossible-log", "Log impossible under the model"),
    LogError: (422, "log-rejected", "The model rejects the log"),
    ModelError: (422, "invalid-model", "Not a valid model artifact"),
    DriftlocError: (422, "invalid-input", "Invalid input"),
    OperationalError: (503, "database-unavailable", "Database unavailable"),
    DisconnectionError: (503, "database-unavailable", "Database unavailable"),
    PoolTimeoutError: (503, "database-unavailable", "Database unavailable"),
}
_RETRY_AFTER_S = "1"


def _lookup(exc: BaseException) -> tuple[int, str, str] | None:
    for cls in type(exc).__mro__:
        if cls in _TABLE:
            return _TABLE[cls]
    if isinstance(exc, DBAPIError) and exc.connection_invalidated:
        return _TABLE[OperationalError]
    return None


def problem_for(exc: BaseException, instance: str | None = None) -> tuple[Problem, dict[str, str]]:
    """The problem details and response headers for any exception (an unknown one is a 500
    that says nothing of it)."""
    headers: dict[str, str] = {}
    if isinstance(exc, StoredProblem):
        problem = exc.problem.model_copy(update={"instance": instance})
    elif isinstance(exc, ServiceError):
        problem = Problem(
            type=TYPE_PREFIX + exc.slug, title=exc.title, status=exc.status, detail=exc.detail,
            instance=instance, **exc.extensions,
        )
        headers.update(exc.headers)
    elif (entry := _lookup(exc)) is not None:
        status, slug, title = entry
        detail = str(exc) if status < 500 else "the database cannot be reached; retry shortly"
        extra: dict[str, Any] = {"step": exc.step} if isinstance(exc, ImpossibleLogError) else {}
        problem = Problem(
            type=TYPE_PREFIX + slug, title=title, status=status, detail=detail,
            instance=instance, **extra,
        )
        if status == 503:
            headers["Retry-After"] = _RETRY_AFTER_S
    else:
        problem = Problem(
            type=TYPE_PREFIX + "internal-error", title="Internal server error", status=500,
            detail="an unexpected error occurred; it has been logged", instance=instance,
        )
    return problem, headers
