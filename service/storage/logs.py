"""Read side of the stored logs: one log, a drifter's logs page by page, each with its region and
its track's last point (:class:`StoredLog`; the API's views are :class:`service.schemas.LogOut`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.errors import LogNotFound
from service.storage.drifters import get_drifter
from service.storage.pagination import Keyset, parse_datetime, parse_int
from service.storage.tables import Log, LogStatus, Region
from service.storage.tracks import last_points

LOG_ORDER = Keyset(columns=(Log.start_time, Log.id), parsers=(parse_datetime, parse_int))


def get_log_row(session: Session, drifter_id: str, log_id: str) -> Log:
    row = session.scalar(select(Log).where(Log.drifter_id == drifter_id, Log.log_id == log_id))
    if row is None:
        get_drifter(session, drifter_id)  # 404 names the drifter when it is the one unknown
        raise LogNotFound(f"drifter {drifter_id!r} has no log {log_id!r}")
    return row


@dataclass(frozen=True, eq=False)
class StoredLog:
    """A stored log with what its views show: the row, its region and its track's last point
    (:func:`~service.storage.tracks.point_at`'s fields), both ``None`` until it is done."""

    row: Log
    region: Region | None = None
    last: Mapping[str, Any] | None = None


def stored_logs(session: Session, rows: Sequence[Log]) -> list[StoredLog]:
    """``rows`` with the region and last point of the processed ones (two queries for any
    number of logs), in the order of ``rows``."""
    ids = [r.id for r in rows]
    if not ids:
        return []
    regions = {g.log_pk: g for g in session.scalars(select(Region).where(Region.log_pk.in_(ids)))}
    lasts = last_points(session, [r.id for r in rows if r.status == LogStatus.done])
    return [StoredLog(r, regions.get(r.id), lasts.get(r.id)) for r in rows]


def list_logs(
    session: Session, drifter_id: str, *, limit: int, cursor: str | None
) -> tuple[list[StoredLog], str | None]:
    get_drifter(session, drifter_id)
    rows, nxt = LOG_ORDER.page(
        session, select(Log).where(Log.drifter_id == drifter_id), limit=limit, cursor=cursor
    )
    return stored_logs(session, rows), nxt


#: failed logs across the fleet, oldest first (the ``status`` index finds them)
FAILED_ORDER = Keyset(columns=(Log.id,), parsers=(parse_int,))


def list_failed(
    session: Session, *, drifter_id: str | None, limit: int, cursor: str | None
) -> tuple[list[StoredLog], str | None]:
    """The logs stored ``failed`` (of one drifter if given) with their problem and attempts, in
    the order they were stored: what an operator reprocesses after a fix."""
    stmt = select(Log).where(Log.status == LogStatus.failed)
    if drifter_id is not None:
        stmt = stmt.where(Log.drifter_id == drifter_id)
    rows, nxt = FAILED_ORDER.page(session, stmt, limit=limit, cursor=cursor)
    return stored_logs(session, rows), nxt


def track_warnings(session: Session, drifter_id: str, log_ids: Sequence[str]) -> list[str]:
    """The warnings of the drifter's logs ``log_ids`` (those a track shows), each as
    ``"log_id: sentence"``, in the order of ``log_ids``' first appearance."""
    wanted = list(dict.fromkeys(log_ids))
    if not wanted:
        return []
    query = select(Log.log_id, Log.warnings).where(Log.drifter_id == drifter_id, Log.log_id.in_(wanted))
    rows = {lid: w for lid, w in session.execute(query).all()}
    return [f"{lid}: {w}" for lid in wanted for w in (rows.get(lid) or ())]


def track_holds(
    session: Session, drifter_id: str, log_ids: Sequence[str]
) -> dict[str, tuple[datetime, datetime | None, datetime | None]]:
    """``(start_time, held_from, held_until)`` of each of the drifter's logs ``log_ids`` whose
    model's matrices were held (the log ran past, or started before, the time its model covers;
    revision 0010); logs that lie inside are left out."""
    wanted = list(dict.fromkeys(log_ids))
    if not wanted:
        return {}
    query = select(Log.log_id, Log.start_time, Log.held_from, Log.held_until).where(
        Log.drifter_id == drifter_id,
        Log.log_id.in_(wanted),
        (Log.held_from.is_not(None)) | (Log.held_until.is_not(None)),
    )
    return {lid: (start, hf, hu) for lid, start, hf, hu in session.execute(query).all()}
