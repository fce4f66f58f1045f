"""The events of a log that became done, as the JSON documents the forwarder sends.

* ``track``: the track summary (the ``LogOut`` that ``POST /drifters/{id}/logs`` answers);
* ``surfaced``: the drifter surfaced and its log was localized (every done log): where and when
  its track ends;
* ``left_domain``: the track ended outside the model's domain (its last point has no water
  cell, cell ``-1``: models with open edges);
* ``entered_region``: the region of the track's last point differs from the one of the
  drifter's previous track (the done log before it by start time); a drifter's first track
  enters nothing;
* ``overdue``: no log within the drifter's surfacing interval plus the grace since its last fix,
  with the prediction for now attached, once per overdue spell (:mod:`service.forwarding.overdue`).

Every document has the same envelope: ``event``, ``event_id`` (``drifter/log/event``: the same for
every destination and every retry, for receivers that drop duplicates), ``drifter_id``,
``log_id``, ``time`` (the track's last point, ISO 8601 UTC) and ``data``."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from sqlalchemy import and_, or_, select
from sqlalchemy.orm import Session

from service.schemas import LogOut, log_outs
from service.storage.logs import stored_logs
from service.storage.tables import Log, LogStatus, Region, TrackRecord
from service.storage.tracks import decode


class EventType(StrEnum):
    track = "track"
    surfaced = "surfaced"
    left_domain = "left_domain"
    entered_region = "entered_region"
    overdue = "overdue"


@dataclass(frozen=True)
class Event:
    log_pk: int
    drifter_id: str
    type: EventType
    document: dict[str, Any]  #: the JSON object sent


def _previous_region(session: Session, row: Log) -> tuple[str, Region] | None:
    """The log id and region of the drifter's done log before ``row`` (by start time, then
    storage order), if any."""
    earlier = or_(Log.start_time < row.start_time, and_(Log.start_time == row.start_time, Log.id < row.id))
    found = session.execute(
        select(Log.log_id, Region)
        .join(Region, Region.log_pk == Log.id)
        .where(Log.drifter_id == row.drifter_id, Log.status == LogStatus.done, earlier)
        .order_by(Log.start_time.desc(), Log.id.desc())
        .limit(1)
    ).first()
    return None if found is None else (found[0], found[1])


def _left_domain(session: Session, log_pk: int) -> bool:
    """Whether the stored track of ``log_pk`` ends outside the domain (last cell < 0)."""
    record = session.get(TrackRecord, log_pk)
    return record is not None and record.n_points > 0 and int(decode([record], [""]).cells[-1]) < 0


def _document(event: EventType, out: LogOut, data: dict[str, Any]) -> dict[str, Any]:
    assert out.last is not None
    return {
        "event": event.value,
        "event_id": f"{out.drifter_id}/{out.log_id}/{event.value}",
        "drifter_id": out.drifter_id,
        "log_id": out.log_id,
        "time": out.last.model_dump(mode="json")["time"],
        "data": data,
    }


def log_events(session: Session, rows: Sequence[Log]) -> list[Event]:
    """The events of the done logs ``rows``, in the order of ``rows`` (a log's in the order of
    :class:`EventType`)."""
    events: list[Event] = []
    for row, out in zip(rows, log_outs(stored_logs(session, rows)), strict=True):
        if out.last is None:  # not done (or its track is gone): nothing to tell
            continue
        last = out.last.model_dump(mode="json")
        region = out.region.model_dump(mode="json") if out.region is not None else None
        found: list[tuple[EventType, dict[str, Any]]] = [
            (EventType.track, out.model_dump(mode="json")),
            (EventType.surfaced, {"position": last, "region": region, "track_url": out.track_url}),
        ]
        if _left_domain(session, row.id):
            found.append((EventType.left_domain, {"position": last, "region": region}))
        previous = _previous_region(session, row)
        if out.region is not None and previous is not None and previous[1].label != out.region.label:
            found.append((EventType.entered_region, {
                "region": region, "position": last,
                "previous_region": {"label": previous[1].label, "kind": previous[1].kind},
                "previous_log_id": previous[0],
            }))
        events += [Event(row.id, row.drifter_id, kind, _document(kind, out, data)) for kind, data in found]
    return events
