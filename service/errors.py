"""Domain exceptions of the service: plain exceptions raised where a problem is found.

Each :class:`ServiceError` subclass names its problem (HTTP status, type slug, title) as class
data; the answer made of it, RFC 9457 problem details, is :func:`service.problems.problem_for`
(the HTTP API's framework errors on top: :mod:`service.api.problems`). Nothing here knows a web
framework or the database.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from http import HTTPStatus
from typing import Any, ClassVar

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


class BodyTooLarge(ServiceError):
    """A request body or zenoh payload above ``DRIFTLOC_MAX_BODY_BYTES``."""

    status, slug, title = 413, "body-too-large", HTTPStatus.REQUEST_ENTITY_TOO_LARGE.phrase

    @classmethod
    def over(cls, limit: int) -> BodyTooLarge:
        return cls(f"request body larger than the limit of {limit} bytes")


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
        """From pydantic's error dicts (``loc`` prefixed with ``prefix``): ``errors`` as
        :func:`field_errors`, the detail one ``loc: msg`` per problem."""
        errs = field_errors(
            [{**e, "loc": (prefix, *e.get("loc", ()))} if prefix else e for e in errors]
        )
        return cls(_summary(errs), errors=errs)


class InvalidCursor(ServiceError):
    status, slug, title = 422, "invalid-cursor", "Invalid pagination cursor"


class TooManyFailures(ServiceError):
    """Too many requests without a valid key from one client address (``Retry-After``)."""

    status, slug, title = 429, "too-many-failures", "Too many failed authentications"


class TooManyUploads(ServiceError):
    """A drifter key past its upload rate (``Retry-After``); the upload is kept as a rejected log."""

    status, slug, title = 429, "too-many-uploads", "Too many uploads"


class NotAcceptable(ServiceError):
    status, slug, title = 406, "not-acceptable", "No acceptable representation"


class ModelUnavailable(ServiceError):
    status, slug, title = 503, "model-unavailable", "Model cannot be loaded"


class Overloaded(ServiceError):
    status, slug, title = 503, "overloaded", "Too many requests in flight"


class NotReady(ServiceError):
    status, slug, title = 503, "not-ready", "Service not ready"


# --------------------------------------------------------------------------- validation errors


def _summary(errors: Sequence[Mapping[str, Any]]) -> str:
    return "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors)


def field_errors(errors: Sequence[Any]) -> list[dict[str, Any]]:
    """pydantic / FastAPI error dicts as ``{"loc", "msg", "type"}`` (no input echoed back)."""
    out = []
    for err in errors:
        loc = [p if isinstance(p, int) else str(p) for p in err.get("loc", ())]
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        out.append({"loc": loc, "msg": msg, "type": str(err.get("type", "value_error"))})
    return out
