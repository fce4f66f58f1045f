"""Uploads refused for their content, kept verbatim with their problem (``rejected_logs``): stored
once per drifter and content, listed for operators page by page, and marked ``accepted`` when a
reprocessing after a fix stored them as a log."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service.errors import RejectedLogNotFound
from service.problems import Problem
from service.storage.engine import DIALECT_INSERTS
from service.storage.pagination import Keyset, parse_int
from service.storage.tables import RejectedLog, RejectedStatus
from service.storage.types import utcnow

REJECTED_ORDER = Keyset(columns=(RejectedLog.id,), parsers=(parse_int,))
_TABLE = RejectedLog.__table__
_ADD = {
    name: dialect(_TABLE).on_conflict_do_nothing(index_elements=["drifter_id", "content_sha256"])
    for name, dialect in DIALECT_INSERTS.items()
}


def readable_log_id(text: str) -> str | None:
    """The ``log_id`` of a JSON upload if it has a string one of a storable length."""
    try:
        doc = json.loads(text)
    except ValueError:
        return None
    log_id = doc.get("log_id") if isinstance(doc, dict) else None
    return log_id if isinstance(log_id, str) and 0 < len(log_id) <= _TABLE.c.log_id.type.length else None


def store_rejected(session: Session, drifter_id: str, raw: str, problem: Problem) -> int:
    """Keep a refused upload with its problem (once per drifter and content: a drifter sending
    the same bad log again adds nothing), commit; its id."""
    digest = hashlib.sha256(raw.encode()).hexdigest()
    conn = session.connection()
    conn.execute(
        _ADD[conn.dialect.name],
        {
            "drifter_id": drifter_id,
            "log_id": readable_log_id(raw),
            "content_sha256": digest,
            "raw": raw,
            "received_at": utcnow(),
            "problem": problem.model_dump(mode="json", exclude_none=True),
            "status": RejectedStatus.rejected,
        },
    )
    rejected_id = conn.scalar(
        select(_TABLE.c.id).where(_TABLE.c.drifter_id == drifter_id, _TABLE.c.content_sha256 == digest)
    )
    session.commit()
    return int(rejected_id)


def rejected_path(rejected_id: int) -> str:
    return f"/rejected-logs/{rejected_id}"


def get_rejected(session: Session, rejected_id: int) -> RejectedLog:
    row = session.get(RejectedLog, rejected_id)
    if row is None:
        raise RejectedLogNotFound(f"no rejected log {rejected_id}")
    return row


def list_rejected(
    session: Session, *, drifter_id: str | None, status: RejectedStatus | None, limit: int, cursor: str | None
) -> tuple[list[RejectedLog], str | None]:
    """Rejected uploads by id (oldest first), of one drifter and/or one status if given."""
    stmt = select(RejectedLog)
    if drifter_id is not None:
        stmt = stmt.where(RejectedLog.drifter_id == drifter_id)
    if status is not None:
        stmt = stmt.where(RejectedLog.status == status)
    return REJECTED_ORDER.page(session, stmt, limit=limit, cursor=cursor)


def record_outcome(session: Session, row: RejectedLog, *, problem: dict[str, Any] | None) -> None:
    """After a reprocessing: ``accepted`` (``problem`` is ``None``) or still ``rejected`` with the
    new problem; commits."""
    values: dict[str, Any] = {"reprocessed_at": utcnow()}
    if problem is None:
        values["status"] = RejectedStatus.accepted
    else:
        values["problem"] = problem
    session.execute(update(RejectedLog).where(RejectedLog.id == row.id).values(**values))
    session.commit()
    session.refresh(row)
