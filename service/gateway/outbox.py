"""The outbox of track summaries: every log that becomes ``done`` is published once on zenoh,
however it was uploaded (HTTP, zenoh, reprocessing after a rebuild).

The upload path writes nothing extra: a done log whose ``published_at`` is empty is in the
outbox (the partial index ``ix_logs_unpublished`` holds exactly those). The zenoh gateway tails
it (:func:`publish_pending`), so zenoh stays out of the API and the job workers, and a summary
is not lost when a process dies between storing a track and publishing it: delivery is at least
once (a gateway that dies between sending and marking sends the batch again). On PostgreSQL the
batch is locked with ``SKIP LOCKED``, so several gateways share the work instead of each
sending everything.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import timedelta

from sqlalchemy.orm import Session

from service.schemas import LogOut, log_outs
from service.storage.logs import stored_logs
from service.storage.outbox import mark_taken, take_pending
from service.storage.tables import UNPUBLISHED, Log
from service.storage.types import utcnow

#: logs taken per pass (one transaction)
BATCH = 100


@dataclass(frozen=True)
class Published:
    sent: int  #: summaries published
    skipped: int  #: marked published without sending: processed more than ``max_age_s`` ago

    @property
    def taken(self) -> int:
        return self.sent + self.skipped


def publish_pending(
    session: Session, publish: Callable[[LogOut], None], *, batch: int = BATCH, max_age_s: float | None = 3600.0
) -> Published:
    """Take up to ``batch`` done logs not published yet (oldest first), call ``publish`` with
    the summary of each processed at most ``max_age_s`` seconds ago (``None``: every one), mark
    them all published and commit. If ``publish`` raises, nothing is marked (the transaction is
    rolled back) and the exception propagates: the next call sends the batch again."""
    try:
        rows = take_pending(session, UNPUBLISHED, batch=batch)
        if not rows:
            session.commit()
            return Published(0, 0)
        now = utcnow()
        cutoff = None if max_age_s is None else now - timedelta(seconds=max_age_s)
        fresh = [r for r in rows if cutoff is None or r.processed_at is None or r.processed_at >= cutoff]
        for out in log_outs(stored_logs(session, fresh)):
            publish(out)
        mark_taken(session, Log.published_at, rows, now)
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return Published(len(fresh), len(rows) - len(fresh))
