"""Leases on stored logs: a random token with an expiry on the ``logs`` row says which request may
write a log's result. A lease is taken when nobody holds it (never taken, released, expired, or
abandoned by this process after the database went away); only its holder's writes count, so a
log is processed into one stored result even under concurrent duplicates and crashes."""

from __future__ import annotations

import logging
import threading
import uuid
from collections import OrderedDict
from datetime import datetime, timedelta

from sqlalchemy import or_, update
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value
from sqlalchemy.sql.elements import ColumnElement

from service.errors import ProcessingFailed
from service.problems import problem_for
from service.schemas import log_path
from service.storage.tables import Log, LogStatus
from service.storage.types import utcnow

log = logging.getLogger(__name__)


def lease_until(lease_s: float) -> datetime:
    return utcnow() + timedelta(seconds=lease_s)


class AbandonedLeases:
    """Lease tokens this process gave up without being able to release them (the database went
    away while it processed the log): their logs may be taken over at once (a retry of the
    upload, the recovery sweep) instead of after the lease expires. Bounded; thread-safe."""

    def __init__(self, size: int = 10_000) -> None:
        self.size = size
        self._tokens: OrderedDict[str, None] = OrderedDict()
        self._lock = threading.Lock()

    def add(self, token: str) -> None:
        with self._lock:
            self._tokens[token] = None
            while len(self._tokens) > self.size:
                self._tokens.popitem(last=False)

    def discard(self, token: str | None) -> None:
        with self._lock:
            self._tokens.pop(token or "", None)

    def tokens(self) -> list[str]:
        with self._lock:
            return list(self._tokens)


#: per process: a token is a random uuid, so no other process holds the same
ABANDONED = AbandonedLeases()


def takeable() -> ColumnElement[bool]:
    """A log's lease is free: never taken, released, expired, or abandoned by this process."""
    free = [Log.lease_until.is_(None), Log.lease_until < utcnow()]
    if tokens := ABANDONED.tokens():
        free.append(Log.lease_token.in_(tokens))
    return or_(*free)


def claim(session: Session, row: Log, lease_s: float, max_attempts: int | None = None) -> str | None:
    """Take the lease of a ``received`` log nobody holds (or whose holder died) or of an
    ``unmatched`` log, counting the attempt (``attempts``); the new token, or ``None`` if another
    request holds it.

    A ``received`` log free again after ``max_attempts`` attempts (each one died or failed
    unexpectedly: a log that crashes the process would otherwise be retried forever, by every
    worker's recovery sweep) is stored ``failed`` instead, with a
    :class:`~service.errors.ProcessingFailed` problem, which is raised."""
    token = uuid.uuid4().hex
    where = [Log.id == row.id, Log.status.in_([LogStatus.received, LogStatus.unmatched]), takeable()]
    if max_attempts is not None:
        where.append(or_(Log.status == LogStatus.unmatched, Log.attempts < max_attempts))
    attempts = session.execute(
        update(Log)
        .where(*where)
        .values(lease_token=token, lease_until=lease_until(lease_s), attempts=Log.attempts + 1)
        .returning(Log.attempts),
        execution_options={"synchronize_session": False},
    ).scalar_one_or_none()
    session.commit()
    if attempts is not None:
        ABANDONED.discard(row.lease_token)
        set_committed_value(row, "attempts", attempts)  # the track summary shows this attempt
        return token
    if max_attempts is not None:
        _give_up(session, row, max_attempts)
    return None


def _give_up(session: Session, row: Log, max_attempts: int) -> None:
    """Store a free ``received`` log with ``max_attempts`` attempts as ``failed`` (and raise its
    problem); nothing if it is not one (held, or processed meanwhile)."""
    exc = ProcessingFailed(
        f"processing log {row.log_id!r} of drifter {row.drifter_id!r} failed {max_attempts} times "
        "(the process running it died or hit an unexpected error each time); it is not tried again "
        "automatically: the operators have its problem and the upload verbatim",
        log_url=log_path(row.drifter_id, row.log_id),
    )
    res = session.execute(
        update(Log)
        .where(Log.id == row.id, Log.status == LogStatus.received, takeable(), Log.attempts >= max_attempts)
        .values(
            status=LogStatus.failed, problem=problem_for(exc)[0].model_dump(mode="json", exclude_none=True),
            lease_token=None, lease_until=None, processed_at=utcnow(),
        ),
        execution_options={"synchronize_session": False},
    )
    session.commit()
    if res.rowcount == 1:
        log.error("log %s/%s failed %d times; stored as failed", row.drifter_id, row.log_id, max_attempts)
        raise exc


def reopen(session: Session, row: Log) -> bool:
    """Make a ``failed`` log claimable again for an operator's reprocessing after a fix: status
    ``received``, no lease, no problem, its attempts counted afresh (so the attempt bound holds
    again from zero); commits. ``False`` if it was not failed any more (reopened or processed by
    another request meanwhile)."""
    res = session.execute(
        update(Log)
        .where(Log.id == row.id, Log.status == LogStatus.failed)
        .values(status=LogStatus.received, problem=None, lease_token=None, lease_until=None, attempts=0),
        execution_options={"synchronize_session": False},
    )
    session.commit()
    if res.rowcount == 1:
        log.info("log %s/%s reopened for reprocessing", row.drifter_id, row.log_id)
    return res.rowcount == 1
