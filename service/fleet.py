"""Read side of the fleet: drifters and their stored logs, as API schemas."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.errors import DrifterNotFound, LogNotFound
from service.models import Drifter, Log, LogStatus, Region
from service.pagination import Keyset, parse_datetime, parse_int, parse_str
from service.schemas import DrifterOut, LogDetail, LogOut, PointOut
from service.tracks import last_points

DRIFTER_ORDER = Keyset(columns=(Drifter.id,), parsers=(parse_str,))
LOG_ORDER = Keyset(columns=(Log.start_time, Log.id), parsers=(parse_datetime, parse_int))


def get_drifter(session: Session, drifter_id: str) -> Drifter:
    row = session.get(Drifter, drifter_id)
    if row is None:
        raise DrifterNotFound(f"no drifter {drifter_id!r} has posted a log")
    return row


def list_drifters(
    session: Session, *, limit: int, cursor: str | None
) -> tuple[list[DrifterOut], str | None]:
    rows, nxt = DRIFTER_ORDER.page(session, select(Drifter), limit=limit, cursor=cursor)
    return [DrifterOut.from_row(r) for r in rows], nxt


def get_log_row(session: Session, drifter_id: str, log_id: str) -> Log:
    row = session.scalar(select(Log).where(Log.drifter_id == drifter_id, Log.log_id == log_id))
    if row is None:
        get_drifter(session, drifter_id)  # 404 names the drifter when it is the one unknown
        raise LogNotFound(f"drifter {drifter_id!r} has no log {log_id!r}")
    return row


def log_outs(session: Session, rows: Sequence[Log]) -> list[LogOut]:
    """API views of stored logs, with region and last point of the processed ones (two
    queries for any number of logs)."""
    ids = [r.id for r in rows]
    if not ids:
        return []
    regions = {g.log_pk: g for g in session.scalars(select(Region).where(Region.log_pk.in_(ids)))}
    lasts = last_points(session, [r.id for r in rows if r.status == LogStatus.done])
    return [
        LogOut.from_row(r, region=regions.get(r.id), last=PointOut(**lasts[r.id]) if r.id in lasts else None)
        for r in rows
    ]


def log_detail(session: Session, row: Log) -> LogDetail:
    (out,) = log_outs(session, [row])
    return LogDetail(**out.model_dump(), raw=row.raw)


def list_logs(
    session: Session, drifter_id: str, *, limit: int, cursor: str | None
) -> tuple[list[LogOut], str | None]:
    get_drifter(session, drifter_id)
    rows, nxt = LOG_ORDER.page(
        session, select(Log).where(Log.drifter_id == drifter_id), limit=limit, cursor=cursor
    )
    return log_outs(session, rows), nxt
