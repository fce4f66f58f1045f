"""The one ingest pipeline for compass logs: every gateway (HTTP, zenoh) calls
:func:`ingest_upload`, which authorizes the caller (a drifter key for its own drifter, or an admin
key), parses the bytes (:mod:`service.ingest.parse`) and hands the log to :func:`ingest_log`.

Steps, in two short transactions so no lock is held while localizing:

1. store the raw log with status ``received`` and a lease (unique ``(drifter_id, log_id)``), and
   choose the model (region contains the start fix, same depth, valid at the start time);
   commit;
2. localize with :func:`driftloc.hmm.localize` on the cached model;
3. store the track, region and the drifter's last position in the transaction that flips the
   status to ``done`` (or store the problem with ``unmatched`` / ``failed``).

The same statements run on SQLite and PostgreSQL (built once per backend: only the ``INSERT ...
ON CONFLICT DO NOTHING`` constructor differs). A one-statement variant of steps 1 and 3 for
PostgreSQL (data-modifying CTEs in autocommit mode) saved about 11 % of the server's CPU per
upload in ``bench/service_load.py``, too little for a second code path.

Idempotency: a second upload of the same ``(drifter_id, log_id)`` with the same content gets the
stored result (``done``) or the stored problem (``failed``); an ``unmatched`` log is matched again
(a model may have been registered since); a log still being processed elsewhere is
:class:`~service.errors.LogInProgress` at once (the gateways wait and look again:
:meth:`service.services.Services.upload_async`), and one whose lease expired (its process died)
is taken over. Other content under the same id is
a :class:`~service.errors.LogConflict`. The lease is a random token: only its holder may write the
result, so a log is processed into one stored result even under concurrent duplicates.

Crash safety: a log left ``received`` by a request that died (the process was killed, or the
database went away so the lease could not be given back) is processed by the next upload of it or
by :mod:`service.ingest.recovery`'s sweep once its lease expired; a lease this process had to
abandon (:data:`~service.ingest.leases.ABANDONED`) may be taken over at once
(:mod:`service.ingest.leases`).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import threading
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numba
import numpy as np
from sqlalchemy import and_, bindparam, insert, or_, select, update
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value

from driftloc.analysis import RegionAt
from driftloc.errors import ImpossibleLogError, LogError
from driftloc.hmm import LocalizeOptions, Track, localize
from driftloc.log import CompassLog
from service.access import UPLOAD_ROLES, Principal, authorize, missing_key
from service.errors import (
    InvalidRequest,
    LogConflict,
    LogInFuture,
    LogInProgress,
    LogNotFailed,
    LogRejected,
    NoMatchingModel,
    ServiceError,
    WorkOverBudget,
)
from service.ingest.dropped import DROPPED
from service.ingest.known import KnownDrifters
from service.ingest.leases import ABANDONED, claim, lease_until, reopen
from service.ingest.parse import check_times, content_hash, parse_upload
from service.problems import StoredProblem, problem_for
from service.schemas import LogOut, PointOut, RegionOut, log_path
from service.storage.drifters import check_drifter_id
from service.storage.engine import DIALECT_INSERTS
from service.storage.keys import authenticate
from service.storage.logs import stored_logs
from service.storage.modelcache import LoadedModel
from service.storage.registry import ModelRegistry
from service.storage.rejected import record_outcome, rejected_path, store_rejected
from service.storage.tables import Drifter, Log, LogStatus, ModelRecord, Region, RejectedLog
from service.storage.tracks import point_at, utc, write_track
from service.storage.types import parse_utc, utcnow

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IngestOptions:
    """Timing of the idempotency protocol (see the module docstring) and the log limits."""

    lease_s: float = 60.0
    numba_threads: int = 1  #: threads of one localization (``Settings.numba_threads_per_localization``)
    #: bounds the localizations running at once in this process, whoever runs them (uploads, the
    #: recovery sweep, reprocessing; ``None``: no bound): ``Settings.concurrency`` slots
    localize_slots: threading.Semaphore | None = field(default=None, compare=False)
    #: the drifters this process knows to be stored, whose row an upload need not add (``None``:
    #: every upload adds it unless it exists)
    known_drifters: KnownDrifters | None = field(default=None, compare=False)
    max_future_s: float | None = 3600.0  #: how far in the future a log may end (clock skew)
    #: refuse (422) a log whose track would carry warnings (``LocalizeOptions(strict=True)``)
    strict_fixes: bool = False
    #: processing attempts of a log before it is stored ``failed`` (a log crashing its process)
    max_attempts: int = 3
    #: most cells x steps of one localization (its memory and time grow with both; ``None``: no bound)
    max_work: int | None = 100_000_000
    #: a log outside the time its model covers: "hold" the nearest matrix (the track says so) or
    #: "refuse" it (:class:`driftloc.hmm.LocalizeOptions`' ``validity``)
    validity: str = "hold"

    @functools.cached_property
    def localize_options(self) -> LocalizeOptions:
        """The :class:`LocalizeOptions` of the uploads' localizations (checked once, then kept)."""
        return LocalizeOptions(strict=self.strict_fixes, validity=self.validity)  # type: ignore[arg-type]


@dataclass(frozen=True)
class IngestResult:
    log: LogOut
    replayed: bool  #: the stored result of an earlier upload of the same log


# Statements of the upload path, built once: a request only binds its values (building and
# hashing a statement per request cost more than running it). The SET clause of an update is
# the bound keys that name columns; parameters of the WHERE clause start with ``b_``.
_LOGS = Log.__table__
_DRIFTERS = Drifter.__table__
_REGIONS = Region.__table__
#: per backend: add the drifter unless it exists; add the log unless ``(drifter_id, log_id)``
#: exists (its id, or no row)
_ADD_DRIFTER = {
    name: dialect(_DRIFTERS).on_conflict_do_nothing(index_elements=["id"]) for name, dialect in DIALECT_INSERTS.items()
}
_ADD_LOG = {
    name: dialect(_LOGS).on_conflict_do_nothing(index_elements=["drifter_id", "log_id"]).returning(_LOGS.c.id)
    for name, dialect in DIALECT_INSERTS.items()
}
#: the log ``b_id`` while the lease ``b_token`` holds it
_LEASE_HOLDS = and_(_LOGS.c.id == bindparam("b_id"), _LOGS.c.lease_token == bindparam("b_token"))
_FLIP = update(_LOGS).where(_LEASE_HOLDS)
_ADD_REGION = insert(_REGIONS)
_DRIFTER_IS_BEHIND = and_(
    _DRIFTERS.c.id == bindparam("b_drifter"),
    or_(_DRIFTERS.c.last_time.is_(None), _DRIFTERS.c.last_time <= bindparam("b_end")),
)
_MOVE_DRIFTER = update(_DRIFTERS).where(_DRIFTER_IS_BEHIND)

def ingest_upload(
    session: Session,
    registry: ModelRegistry,
    drifter_id: str,
    raw: bytes,
    *,
    max_steps: int,
    options: IngestOptions = IngestOptions(),
    api_key: str | None = None,
    principal: Principal | None = None,
) -> IngestResult:
    """Authorize, parse an uploaded JSON log and :func:`ingest_log` it: what a gateway calls
    with the bytes it received (stored verbatim as ``raw``).

    The caller is ``principal`` when the gateway authenticated it already (HTTP: the
    ``Authorization`` header, by :class:`service.api.auth.AuthMiddleware`); otherwise ``api_key``,
    the key the upload carried (zenoh: its attachment or envelope), is authenticated here
    (:class:`~service.errors.Unauthorized` without a valid one). Either way only an admin key or
    the drifter key of ``drifter_id`` may upload (:class:`~service.errors.Forbidden`); nothing
    is parsed or stored before that.
    """
    if principal is None:
        if not api_key:
            raise missing_key()
        principal = authenticate(session, api_key)
    authorize(principal, UPLOAD_ROLES, drifter_id=drifter_id)
    compass_log = _readable(session, drifter_id, raw, max_steps, options)
    return ingest_log(session, registry, drifter_id, compass_log, raw=raw.decode("utf-8", "replace"), options=options)


def _readable(session: Session, drifter_id: str, raw: bytes, max_steps: int, options: IngestOptions) -> CompassLog:
    """The upload as a log that may be stored; an upload refused for its content
    (:class:`InvalidRequest`, :class:`LogInFuture`) is kept as a rejected log first, one that is
    not JSON only counted (:data:`~service.ingest.dropped.DROPPED`)."""
    check_drifter_id(drifter_id)
    try:
        compass_log = parse_upload(raw, max_steps)
        check_times(compass_log, options.max_future_s)
    except (InvalidRequest, LogInFuture) as exc:
        text = _json_text(raw, exc)
        if text is None:
            DROPPED.add("not_json")
        else:
            rejected_id = store_rejected(session, drifter_id, text, problem_for(exc)[0])
            exc.extensions["rejected_url"] = rejected_path(rejected_id)
        raise
    return compass_log


def _json_text(raw: bytes, exc: ServiceError) -> str | None:
    """The upload as text if it is JSON (whatever its content), else ``None``."""
    errors = exc.extensions.get("errors") or []
    if any(e.get("type") == "json_invalid" for e in errors):
        return None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return None


def ingest_log(
    session: Session,
    registry: ModelRegistry,
    drifter_id: str,
    compass_log: CompassLog,
    *,
    raw: str | None = None,
    options: IngestOptions = IngestOptions(),
    retry_failed: bool = False,
) -> IngestResult:
    """Store, localize and record one compass log of ``drifter_id`` (blocking: call it from a
    worker thread). ``raw`` is the upload verbatim (default: the log's canonical JSON).
    ``retry_failed``: a stored ``failed`` log of the same content is processed again (its
    attempts counted afresh) instead of answered with its stored problem (an operator's
    reprocessing after a fix, :func:`reprocess_failed`).

    Returns the stored log with its track summary. Raises (after storing the log)
    :class:`NoMatchingModel` (``unmatched``) or :class:`LogRejected` (``failed``); and
    :class:`LogConflict`, :class:`LogInProgress`, :class:`StoredProblem` for re-uploads.
    """
    check_drifter_id(drifter_id)
    check_times(compass_log, options.max_future_s)  # again for callers other than ingest_upload
    digest = content_hash(compass_log)
    token = uuid.uuid4().hex
    stored = _store_received(
        session, registry, drifter_id, compass_log, raw, digest, token, options.lease_s, known=options.known_drifters
    )
    if stored is not None:
        row, match = stored
        return IngestResult(process_log(session, registry, row, compass_log, token, options=options, match=match), False)
    return _resume(session, registry, drifter_id, compass_log, digest, options, retry_failed=retry_failed)


#: the model a log is for, or why there is none
Match = ModelRecord | NoMatchingModel


def _pick(
    session: Session, registry: ModelRegistry, compass_log: CompassLog, here: Sequence[ModelRecord] | None = None
) -> Match:
    """The model of the log, read from the database, or chosen among ``here`` (the active
    models covering its start, read already)."""
    where = {
        "lon": compass_log.start.lon, "lat": compass_log.start.lat, "depth": compass_log.depth_m,
        "when": compass_log.start_time,
    }
    try:
        return registry.pick(session, **where) if here is None else registry.choose(here, **where)
    except NoMatchingModel as exc:
        return exc


def _store_received(
    session: Session,
    registry: ModelRegistry,
    drifter_id: str,
    compass_log: CompassLog,
    raw: str | None,
    digest: str,
    token: str,
    lease_s: float,
    *,
    known: KnownDrifters | None = None,
) -> tuple[Log, Match] | None:
    """Insert the log as ``received`` holding the lease ``token`` (and its drifter, unless
    ``known`` knows it) and find its model in the same transaction (one transaction less per
    upload); ``None`` if the log exists."""
    now = utcnow()
    values = {
        "drifter_id": drifter_id,
        "log_id": compass_log.log_id,
        "content_sha256": digest,
        "raw": raw if raw is not None else compass_log.model_dump_json(),
        "received_at": now,
        "start_time": compass_log.start_time,
        "interval_s": compass_log.interval_s,
        "depth_m": compass_log.depth_m,
        "n_steps": compass_log.n_steps,
        "start_lat": compass_log.start.lat,
        "start_lon": compass_log.start.lon,
        "status": LogStatus.received,
        "lease_token": token,
        "lease_until": lease_until(lease_s),
        "attempts": 1,
    }
    conn = session.connection()
    dialect = conn.dialect.name
    skipped = known is not None and drifter_id in known
    if not skipped:
        conn.execute(_ADD_DRIFTER[dialect], {"id": drifter_id, "created_at": now})
    try:
        log_pk = conn.execute(_ADD_LOG[dialect], values).scalar()
    except IntegrityError:
        if not skipped:
            raise
        session.rollback()  # the drifter is not stored after all: add it
        assert known is not None
        known.discard(drifter_id)
        return _store_received(session, registry, drifter_id, compass_log, raw, digest, token, lease_s, known=known)
    if known is not None:
        known.add(drifter_id)
    if log_pk is None:  # stored already
        session.rollback()
        return None
    row = Log(id=log_pk, **values)  # not in the session: the writes below are Core statements
    match = _pick(session, registry, compass_log)
    session.commit()
    return row, match


def _resume(
    session: Session,
    registry: ModelRegistry,
    drifter_id: str,
    compass_log: CompassLog,
    digest: str,
    options: IngestOptions,
    *,
    retry_failed: bool = False,
) -> IngestResult:
    """A re-upload: replay the stored outcome, take over an abandoned or unmatched log, or
    :class:`LogInProgress` while another request holds it (one look: the caller decides whether
    to wait); with ``retry_failed`` a ``failed`` log is reopened (once) and processed again."""
    while True:
        row = session.scalars(
            select(Log)
            .where(Log.drifter_id == drifter_id, Log.log_id == compass_log.log_id)
            .execution_options(populate_existing=True)
        ).one()
        session.commit()
        if row.content_sha256 != digest:
            raise LogConflict(
                f"drifter {drifter_id!r} already has a log {compass_log.log_id!r} with other "
                "content; give a changed log a new log_id",
                log_url=log_path(drifter_id, compass_log.log_id),
            )
        if row.status == LogStatus.done:
            return IngestResult(LogOut.of(stored_logs(session, [row])[0]), True)
        if row.status == LogStatus.failed and row.problem:
            if not retry_failed:
                raise StoredProblem(row.problem)
            retry_failed = False  # reopened once: failing again is this call's answer
            reopen(session, row)  # or another request reopened it first: either way it is claimable
            continue
        token = claim(session, row, options.lease_s, options.max_attempts)
        if token is not None:
            return IngestResult(process_log(session, registry, row, compass_log, token, options=options), False)
        raise LogInProgress(
            f"log {compass_log.log_id!r} of drifter {drifter_id!r} is being processed by "
            "another request; retry shortly",
            headers={"Retry-After": "1"},
            log_url=log_path(drifter_id, compass_log.log_id),
        )


def reprocess_log(
    session: Session,
    registry: ModelRegistry,
    row: Log,
    *,
    options: IngestOptions = IngestOptions(),
) -> LogOut | None:
    """Process a stored ``unmatched`` log (e.g. after a model covering it was registered) or a
    ``received`` one whose request died; ``None`` if another request holds it. Raises as
    :func:`ingest_log` when it is still unmatched or the model rejects it."""
    token = claim(session, row, options.lease_s, options.max_attempts)
    if token is None:
        return None
    log = CompassLog.model_validate_json(row.raw)
    return process_log(session, registry, row, log, token, options=options)


def reingest(
    session: Session,
    registry: ModelRegistry,
    drifter_id: str,
    raw: str,
    *,
    max_steps: int,
    options: IngestOptions,
    retry_failed: bool = False,
) -> IngestResult:
    """Parse a kept upload (verbatim ``raw``) with today's parser and limits and
    :func:`ingest_log` it: what every reprocessing after a fix calls (:func:`reprocess_rejected`,
    :func:`reprocess_failed`). Raises :class:`InvalidRequest` / :class:`LogInFuture` when its
    content is refused again, otherwise as :func:`ingest_log`."""
    compass_log = parse_upload(raw, max_steps)
    return ingest_log(
        session, registry, drifter_id, compass_log, raw=raw, options=options, retry_failed=retry_failed
    )


def reprocess_rejected(
    session: Session, registry: ModelRegistry, row: RejectedLog, *, max_steps: int, options: IngestOptions
) -> IngestResult:
    """Ingest a rejected upload again (after a fix: a raised limit, a corrected parser, or just
    time passing for a log that was ahead of the clock); it becomes ``accepted`` once it is stored
    as a log, whatever its processing gives. Raises as :func:`ingest_log`; a refusal for its
    content again is stored as its new problem."""
    try:
        result = reingest(session, registry, row.drifter_id, row.raw, max_steps=max_steps, options=options)
    except (InvalidRequest, LogInFuture) as exc:
        record_outcome(session, row, problem=problem_for(exc)[0].model_dump(mode="json", exclude_none=True))
        exc.extensions["rejected_url"] = rejected_path(row.id)
        raise
    except (NoMatchingModel, LogRejected, StoredProblem):
        record_outcome(session, row, problem=None)  # stored as a log, with its own problem
        raise
    record_outcome(session, row, problem=None)
    return result


def reprocess_failed(
    session: Session, registry: ModelRegistry, row: Log, *, max_steps: int, options: IngestOptions
) -> IngestResult:
    """Process a stored ``failed`` log again after a fix (a bug fixed, a raised work budget or
    attempt bound, a model that no longer rejects it): :func:`reingest` of its upload verbatim,
    the failed log reopened with its attempts counted afresh (so a log that still crashes is
    again tried at most ``max_attempts`` times). Answers as an upload would (a failure again is
    stored as the log's new problem and raised); :class:`LogNotFailed` if it is not failed."""
    if row.status != LogStatus.failed:
        raise LogNotFailed(
            f"log {row.log_id!r} of drifter {row.drifter_id!r} is {row.status}, not failed: only failed "
            "logs are reprocessed (an unmatched log is matched again by an upload or a rebuild)",
            log_url=log_path(row.drifter_id, row.log_id),
        )
    return reingest(
        session, registry, row.drifter_id, row.raw, max_steps=max_steps, options=options, retry_failed=True
    )


ReprocessOutcome = Literal["done", "unmatched", "failed", "busy"]


def reprocess_outcome(
    session: Session, registry: ModelRegistry, row: Log, *, options: IngestOptions, context: str
) -> ReprocessOutcome:
    """:func:`reprocess_log` for sweeps over many stored logs: what became of ``row`` instead of
    an exception (``busy``: held by another request, or not processable now)."""
    try:
        out = reprocess_log(session, registry, row, options=options)
    except NoMatchingModel:
        return "unmatched"
    except LogRejected:
        return "failed"
    except ServiceError as exc:
        log.warning("%s log %s/%s: %s", context, row.drifter_id, row.log_id, exc.detail)
        return "busy"
    except SQLAlchemyError:
        raise  # the database is away: the sweep stops and tries again later
    except Exception:  # a bug met by this log: the others are still processed; its attempts bound it
        log.exception("%s log %s/%s failed", context, row.drifter_id, row.log_id)
        return "busy"
    return "busy" if out is None else "done"


def process_log(
    session: Session,
    registry: ModelRegistry,
    row: Log,
    compass_log: CompassLog,
    token: str,
    *,
    options: IngestOptions = IngestOptions(),
    match: Match | None = None,
) -> LogOut:
    """Match (unless ``match`` says already), localize and store the result of a stored log
    whose lease ``token`` we hold."""
    record: ModelRecord | None = None
    try:
        if match is None:
            match = _pick(session, registry, compass_log)
            session.commit()
        if isinstance(match, NoMatchingModel):
            raise match
        record = match
        check_work(record, compass_log, options.max_work)
        loaded = registry.load(record)
        track = localize_loaded(loaded, compass_log, options)
        return _store_track(session, row, token, record, loaded, track)
    except (NoMatchingModel, LogRejected) as exc:
        session.rollback()
        exc.extensions["log_url"] = log_path(row.drifter_id, row.log_id)
        _store_problem(session, row, token, exc, record)
        raise
    except BaseException:
        session.rollback()
        _release(session, row, token)
        raise


def check_work(record: ModelRecord, compass_log: CompassLog, max_work: int | None) -> None:
    """:class:`WorkOverBudget` when localizing the log on the model would take more than
    ``max_work`` cell-steps (the forward-backward keeps (steps + 1) x cells arrays of float64):
    refused before any memory is taken."""
    work = record.n_cells * (compass_log.n_steps + 1)
    if max_work is not None and work > max_work:
        raise WorkOverBudget(
            f"log {compass_log.log_id!r} has {compass_log.n_steps} readings and its model {record.id!r} "
            f"{record.n_cells} cells: {work} cell-steps, more than the budget of {max_work} "
            "(DRIFTLOC_MAX_WORK_CELL_STEPS); split the log into shorter ones"
        )


#: per thread: the numba thread count it was last set to (setting it costs more than the check)
_numba_threads = threading.local()


def localize_loaded(loaded: LoadedModel, compass_log: CompassLog, options: IngestOptions) -> Track:
    """The track of ``compass_log`` on the cached model ``loaded``, as every upload localizes it
    (its metastable regions, the options' fix and validity rules, within the localization
    slots); :class:`LogRejected` when the model refuses the log."""
    threads = min(options.numba_threads, numba.config.NUMBA_NUM_THREADS)
    if getattr(_numba_threads, "n", None) != threads:
        numba.set_num_threads(threads)  # for this thread
        _numba_threads.n = threads
    slots = options.localize_slots if options.localize_slots is not None else contextlib.nullcontext()
    try:
        with slots:
            track = localize(
                loaded.hmm,
                compass_log,
                options.localize_options,
                groups=loaded.model.groups,
                metastable=loaded.model.metastable,
            )
    except ImpossibleLogError as exc:
        raise LogRejected(str(exc), step=exc.step) from exc
    except LogError as exc:
        raise LogRejected(str(exc)) from exc
    return track


def _outcome(**values: object) -> dict[str, object]:
    """The outcome columns of a processed log (releasing its lease) with ``values`` set."""
    return {"lease_token": None, "lease_until": None, "processed_at": utcnow(), **values}


def _taken_over(session: Session, row: Log) -> LogInProgress:
    session.rollback()
    return LogInProgress(
        f"log {row.log_id!r} of drifter {row.drifter_id!r} was taken over by another "
        "request (its lease expired); retry shortly",
        headers={"Retry-After": "1"},
        log_url=log_path(row.drifter_id, row.log_id),
    )


def _show(row: Log, values: dict[str, object]) -> None:
    """``row`` shows the ``values`` written."""
    for key, value in values.items():
        set_committed_value(row, key, value)


def _flip(session: Session, row: Log, token: str, **values: object) -> None:
    """Set the outcome columns if we still hold the lease (and release it); ``row`` then shows
    what was written."""
    values = _outcome(**values)
    res = session.connection().execute(_FLIP, {"b_id": row.id, "b_token": token, **values})
    if res.rowcount != 1:
        raise _taken_over(session, row)
    _show(row, values)


def _store_problem(session: Session, row: Log, token: str, exc: ServiceError, record: ModelRecord | None) -> None:
    problem, _ = problem_for(exc)
    _flip(
        session,
        row,
        token,
        status=LogStatus.unmatched if isinstance(exc, NoMatchingModel) else LogStatus.failed,
        problem=problem.model_dump(mode="json", exclude_none=True),
        model_id=record.id if record is not None else None,
        log_probability=None,
    )
    session.commit()


def _release(session: Session, row: Log, token: str) -> None:
    """Give the lease back after an unexpected error so a retry can process the log now."""
    try:
        session.execute(
            update(Log).where(Log.id == row.id, Log.lease_token == token).values(lease_token=None, lease_until=None)
        )
        session.commit()
    except Exception:  # the database may be what failed: this process may take it over again
        ABANDONED.add(token)
        log.warning("could not release the lease of log %s/%s", row.drifter_id, row.log_id, exc_info=True)
        with contextlib.suppress(Exception):
            session.rollback()


def _metastable_columns(at: RegionAt | None) -> dict[str, object]:
    """The metastable columns of a track's region row (all ``None`` without metastable regions:
    a format-1 model)."""
    if at is None:
        return {}
    return {
        "metastable_region": at.region,
        "metastable_probabilities": {str(k): p for k, p in at.probabilities.items()},
        "metastable_transition": at.transition,
        "exit_7d": at.exit_7d,
    }


def _declination_columns(track: Track) -> dict[str, object]:
    """The declination applied to the log's readings and its World Magnetic Model release."""
    applied = track.declination
    return {
        "declination_deg": None if applied is None else applied.deg,
        "wmm_model": None if applied is None else applied.model,
    }


def edge_and_validity_columns(track: Track) -> dict[str, object]:
    """The open-edge and validity columns of a processed log (revision 0010): when the track's
    most likely path left the domain and the probability of being outside at the end; from when
    the model's last matrix was held (a log past its model's time) and until when its first one
    (a log starting before it). ``None`` where the track stays inside / the log lies inside."""
    validity, outside = track.validity, track.outside
    return {
        "left_domain_at": None if outside is None or outside.left_at is None else utc(outside.left_at),
        "outside_probability": 0.0 if outside is None else float(outside.probability),
        "held_from": None if validity is None else parse_utc(validity.held_from),
        "held_until": None if validity is None else parse_utc(validity.held_until),
    }


def _store_track(
    session: Session,
    row: Log,
    token: str,
    record: ModelRecord,
    loaded: LoadedModel,
    track: Track,
) -> LogOut:
    last = PointOut(**point_at(track, -1))
    groups = loaded.model.groups
    regions = track.regions
    absorption = (
        dict(zip(regions.attractors, np.asarray(regions.absorption).ravel().tolist(), strict=True))
        if regions is not None and regions.absorption is not None
        else {}
    )
    outside = last.cell < 0  # the track left the domain through an open edge
    region = RegionOut(
        label=regions.final if regions is not None else "outside" if outside else groups.label_of(last.cell),
        kind="outside" if outside else groups.kind_of(last.cell),
        cell=last.cell,
        absorption=absorption,
        **_metastable_columns(track.metastable),
    )
    outcome = _outcome(
        status=LogStatus.done, model_id=record.id, problem=None, log_probability=float(track.log_probability),
        warnings=list(track.warnings), **_declination_columns(track),
        **edge_and_validity_columns(track),
    )  # fmt: skip
    position = {
        "b_drifter": row.drifter_id,
        "b_end": last.time,
        "last_time": last.time,
        "last_lat": last.lat,
        "last_lon": last.lon,
        "last_cell": last.cell,
        "last_region_label": region.label,
        "last_region_kind": region.kind,
        "last_log_id": row.log_id,
    }
    _flip(session, row, token, **outcome)
    write_track(session, row.id, track)
    conn = session.connection()
    conn.execute(_ADD_REGION, {"log_pk": row.id, **region.model_dump()})
    conn.execute(_MOVE_DRIFTER, position)
    session.commit()
    return LogOut.from_row(row, region=region, last=last)
