"""Domain exceptions of the service and their ONE mapping to RFC 9457 problem details.

Everything that can go wrong in a request is an exception raised where the problem is found:
the service's own :class:`ServiceError` subclasses (each carrying its status, type slug and
title), the science core's :mod:`driftloc.errors`, request validation errors, Starlette's
``HTTPException`` (404/405/413 ... with its headers kept) and database outages. :func:`problem_for`
turns any of them into a :class:`Problem`: the HTTP API answers with it
(:mod:`service.api.problems`), the zenoh gateway sends it as its error reply, and the ingest
pipeline stores it with a log it could not localize.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from http import HTTPStatus
from typing import Any, ClassVar, Literal

from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.exc import DBAPIError, DisconnectionError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from starlette.exceptions import HTTPException as StarletteHTTPException

from driftloc.errors import DriftlocError, ImpossibleLogError, LogError, ModelError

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


# --------------------------------------------------------------------------- service exceptions


class ServiceError(Exception):
    """Base of the service's domain exceptions: class-level status/slug/title, per-instance
    ``detail``, problem extensions and response headers."""

    status: ClassVar[int] = 500
    slug: ClassVar[str] = "internal-error"
    title: ClassVar[str] = "Internal server error"

    def __init__(
        self, detail: str, *, headers: Mapping[str, str] | None = None, **extensions: Any
    ) -> None:
        super().__init__(detail)
        self.detail = detail
        self.headers = dict(headers or {})
        self.extensions = {k: v for k, v in extensions.items() if v is not None}


class Unauthorized(ServiceError):
    """No API key, or one that is unknown, revoked or malformed (``WWW-Authenticate`` in
    ``headers``)."""

    status, slug, title = 401, "unauthorized", "Authentication required"


class Forbidden(ServiceError):
    """A valid API key without the role, or a drifter key used for another drifter."""

    status, slug, title = 403, "forbidden", "Not allowed"


class NotFound(ServiceError):
    status, slug, title = 404, "not-found", "Not found"


class DrifterNotFound(NotFound):
    slug, title = "drifter-not-found", "Unknown drifter"


class LogNotFound(NotFound):
    slug, title = "log-not-found", "Unknown log"


class ModelNotFound(NotFound):
    slug, title = "model-not-found", "Unknown model"


class RejectedLogNotFound(NotFound):
    slug, title = "rejected-log-not-found", "Unknown rejected log"


class LogConflict(ServiceError):
    status, slug, title = 409, "log-conflict", "Log id already used for other content"


class LogInProgress(ServiceError):
    status, slug, title = 409, "log-in-progress", "The same log is being processed"


class LogNotFailed(ServiceError):
    """A reprocessing asked for a log that is not ``failed`` (done, unmatched, or in progress)."""

    status, slug, title = 409, "log-not-failed", "The log is not failed"


class ModelConflict(ServiceError):
    status, slug, title = 409, "model-conflict", "Model id already registered with other content"


class NoMatchingModel(ServiceError):
    status, slug, title = 422, "no-matching-model", "No model matches the log"


class LogRejected(ServiceError):
    status, slug, title = 422, "log-rejected", "The model rejects the log"


class ProcessingFailed(LogRejected):
    """Processing the log failed ``max_log_attempts`` times (its process died, or hit an
    unexpected error, each time); stored ``failed`` and not tried again."""

    slug, title = "processing-failed", "The log could not be processed"


class WorkOverBudget(LogRejected):
    """Localizing the log on its model (cells x steps) would cost more than the configured
    budget; refused before any work."""

    slug, title = "work-over-budget", "The log is too large for its model"


class InvalidModelArtifact(ServiceError):
    status, slug, title = 422, "invalid-model", "Not a valid model artifact"


class InvalidInput(ServiceError):
    status, slug, title = 422, "invalid-input", "Invalid input"


class LogInFuture(ServiceError):
    status, slug, title = 422, "log-in-future", "Log ends in the future"


class PredictionTimeInvalid(ServiceError):
    """A prediction asked for a time before the drifter's last fix, or past what the validity
    policy and the longest horizon allow."""

    status, slug, title = 422, "prediction-time", "Prediction time out of range"


class NoPrediction(ServiceError):
    """A drifter with no localized log (no fix to start from) or no model to predict with."""

    status, slug, title = 409, "no-prediction", "No prediction possible"


class InvalidRequest(ServiceError):
    """Input that fails validation; ``errors`` lists every problem (as for HTTP requests)."""

    status, slug, title = 422, "validation-error", "Invalid request"

    @classmethod
    def from_errors(cls, errors: Sequence[Any], prefix: str | None = None) -> InvalidRequest:
        errs = field_errors(
            [{**e, "loc": (prefix, *e.get("loc", ()))} if prefix else e for e in errors]
        )
        return cls(_summary(errs), errors=[e.model_dump() for e in errs])


class InvalidCursor(ServiceError):
    status, slug, title = 422, "invalid-cursor", "Invalid pagination cursor"


class TooManyFailures(ServiceError):
    """Too many requests without a valid key from one client address (``Retry-After``)."""

    status, slug, title = 429, "too-many-failures", "Too many failed authentications"


class NotAcceptable(ServiceError):
    status, slug, title = 406, "not-acceptable", "No acceptable representation"


class ModelUnavailable(ServiceError):
    status, slug, title = 503, "model-unavailable", "Model cannot be loaded"


class Overloaded(ServiceError):
    status, slug, title = 503, "overloaded", "Too many requests in flight"


class NotReady(ServiceError):
    status, slug, title = 503, "not-ready", "Service not ready"


class StoredProblem(ServiceError):
    """Replays a problem stored with a log (an idempotent re-upload gets the same answer)."""

    def __init__(self, problem: Mapping[str, Any]) -> None:
        self.problem = Problem.model_validate(problem)
        super().__init__(self.problem.detail or self.problem.title)


# --------------------------------------------------------------------------- the mapping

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
#: problem types of the HTTP errors Starlette raises itself (routing, the body limit)
_HTTP_SLUGS = {
    400: "bad-request", 404: "not-found", 405: "method-not-allowed", 413: "body-too-large",
    415: "unsupported-media-type",
}


def _lookup(exc: BaseException) -> tuple[int, str, str] | None:
    for cls in type(exc).__mro__:
        if cls in _TABLE:
            return _TABLE[cls]
    if isinstance(exc, DBAPIError) and exc.connection_invalidated:
        return _TABLE[OperationalError]
    return None


def _summary(errors: Sequence[FieldError]) -> str:
    return "; ".join(f"{'.'.join(map(str, e.loc))}: {e.msg}" for e in errors)


def field_errors(errors: Sequence[Any]) -> list[FieldError]:
    """pydantic / FastAPI error dicts as :class:`FieldError` (no input echoed back)."""
    out = []
    for err in errors:
        loc = [p if isinstance(p, int) else str(p) for p in err.get("loc", ())]
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        out.append(FieldError(loc=loc, msg=msg, type=str(err.get("type", "value_error"))))
    return out


def problem_for(exc: BaseException, instance: str | None = None) -> tuple[Problem, dict[str, str]]:
    """The problem details and response headers for any exception."""
    headers: dict[str, str] = {}
    if isinstance(exc, StoredProblem):
        problem = exc.problem.model_copy(update={"instance": instance})
    elif isinstance(exc, ServiceError):
        problem = Problem(
            type=TYPE_PREFIX + exc.slug, title=exc.title, status=exc.status, detail=exc.detail,
            instance=instance, **exc.extensions,
        )
        headers.update(exc.headers)
    elif isinstance(exc, RequestValidationError):
        return problem_for(InvalidRequest.from_errors(exc.errors()), instance)
    elif isinstance(exc, StarletteHTTPException):
        phrase = HTTPStatus(exc.status_code).phrase
        detail = exc.detail if isinstance(exc.detail, str) and exc.detail != phrase else None
        slug = _HTTP_SLUGS.get(exc.status_code, f"http-{exc.status_code}")
        problem = Problem(type=TYPE_PREFIX + slug, title=phrase, status=exc.status_code, detail=detail,
                          instance=instance)
        headers.update(exc.headers or {})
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
