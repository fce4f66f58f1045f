"""The ``overdue`` event: a drifter with a declared surfacing interval and no log within the
interval plus the grace (``DRIFTLOC_OVERDUE_GRACE_S``) since its last fix, with its predicted
position for now attached, queued for every destination that wants it once per overdue spell.

A spell is the time after one log: it ends when a newer log becomes the drifter's last.
``drifters.overdue_log_pk`` records the last log whose spell raised its event, and the
deliveries' unique (log, event, destination) makes a second copy impossible. The prediction
runs outside any transaction; the drifter is then taken again (``SKIP LOCKED`` on PostgreSQL)
and queued only if its last log is still the one predicted from and its event not queued yet,
so several forwarders raise each spell once.

The document has the envelope of the log events (:mod:`service.forwarding.events`): ``time`` is
the last fix (where the last track ends), ``data`` holds ``last_fix``, ``surfacing_interval_s``,
``due_at``, ``overdue_at``, ``prediction`` (the ``GET /drifters/{id}/prediction`` document for
the time of the check) and ``prediction_error`` (why there is none, e.g. past the longest
horizon)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import and_, insert, or_, select
from sqlalchemy.orm import Session

from driftloc.errors import DriftlocError
from service.errors import ServiceError
from service.forwarding.config import Destination
from service.forwarding.events import EventType
from service.prediction import PredictionCache, predict_drifter
from service.storage.registry import ModelRegistry
from service.storage.tables import Delivery, DeliveryState, Drifter, Log
from service.storage.types import utcnow


@dataclass(frozen=True)
class Overdue:
    drifter_id: str
    log_pk: int
    log_id: str


def _candidates(session: Session, grace_s: float, now: datetime) -> list[Overdue]:
    """Drifters overdue at ``now`` whose spell has not raised its event (read, no lock)."""
    rows = session.execute(
        select(Drifter, Log.id, Log.log_id)
        .join(Log, and_(Log.drifter_id == Drifter.id, Log.log_id == Drifter.last_log_id))
        .where(
            Drifter.surfacing_interval_s.is_not(None),
            Drifter.last_time.is_not(None),
            or_(Drifter.overdue_log_pk.is_(None), Drifter.overdue_log_pk != Log.id),
        )
        .order_by(Drifter.id)
    ).all()
    out = []
    for drifter, log_pk, log_id in rows:
        late = drifter.overdue_at(grace_s)
        if late is not None and late <= now:
            out.append(Overdue(drifter.id, int(log_pk), log_id))
    session.rollback()
    return out


def _iso(t: datetime | None) -> str | None:
    return None if t is None else t.astimezone(UTC).isoformat().replace("+00:00", "Z")


def _document(drifter: Drifter, item: Overdue, grace_s: float, prediction: dict[str, Any] | None, error: str | None) -> dict[str, Any]:
    return {
        "event": EventType.overdue.value,
        "event_id": f"{item.drifter_id}/{item.log_id}/{EventType.overdue.value}",
        "drifter_id": item.drifter_id,
        "log_id": item.log_id,
        "time": _iso(drifter.last_time),
        "data": {
            "last_fix": {"time": _iso(drifter.last_time), "lat": drifter.last_lat, "lon": drifter.last_lon},
            "surfacing_interval_s": drifter.surfacing_interval_s,
            "due_at": _iso(drifter.due_at()),
            "overdue_at": _iso(drifter.overdue_at(grace_s)),
            "prediction": prediction,
            "prediction_error": error,
        },
    }


def queue_overdue(
    session: Session,
    registry: ModelRegistry,
    destinations: Sequence[Destination],
    *,
    grace_s: float,
    validity: str = "hold",
    max_horizon_s: float = 30 * 86400.0,
    cache: PredictionCache | None = None,
    now: datetime | None = None,
) -> int:
    """Queue the ``overdue`` event of every drifter overdue at ``now`` (default: the current
    time) whose spell has not raised it, for each destination that wants it, and mark the
    spell; the number of spells raised (see the module docs)."""
    now = now or utcnow()
    raised = 0
    for item in _candidates(session, grace_s, now):
        prediction, error = None, None
        try:
            prediction = predict_drifter(
                session, registry, cache, item.drifter_id, [now], validity=validity, max_horizon_s=max_horizon_s
            )
        except (ServiceError, DriftlocError) as exc:  # the event still goes out, saying why there is no prediction
            error = getattr(exc, "detail", None) or str(exc)
        session.rollback()
        try:
            query = select(Drifter).where(Drifter.id == item.drifter_id)
            if session.get_bind().dialect.name == "postgresql":
                query = query.with_for_update(skip_locked=True)
            drifter = session.scalars(query).first()
            current = None if drifter is None else session.scalars(
                select(Log.id).where(Log.drifter_id == drifter.id, Log.log_id == drifter.last_log_id)
            ).first()
            if drifter is None or current != item.log_pk or drifter.overdue_log_pk == item.log_pk:
                session.rollback()  # a new log arrived, or another forwarder raised it
                continue
            document = _document(drifter, item, grace_s, prediction, error)
            values = [
                {
                    "log_pk": item.log_pk, "drifter_id": item.drifter_id, "event": EventType.overdue.value,
                    "destination": d.name, "payload": document, "state": DeliveryState.pending.value,
                    "attempts": 0, "created_at": now, "next_attempt_at": now,
                }
                for d in destinations if d.wants(EventType.overdue)
            ]
            if values:
                session.execute(insert(Delivery), values)
            drifter.overdue_log_pk = item.log_pk
            session.commit()
            raised += 1
        except BaseException:
            session.rollback()
            raise
    return raised
