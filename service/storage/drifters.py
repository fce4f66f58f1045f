"""Read side of the fleet's drifters: one drifter, and the fleet page by page (as API schemas)."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.errors import DrifterNotFound
from service.schemas import DrifterOut
from service.storage.pagination import Keyset, parse_str
from service.storage.tables import Drifter

DRIFTER_ORDER = Keyset(columns=(Drifter.id,), parsers=(parse_str,))


def get_drifter(session: Session, drifter_id: str) -> Drifter:
    row = session.get(Drifter, drifter_id)
    if row is None:
        raise DrifterNotFound(f"no drifter {drifter_id!r} has posted a log")
    return row


def list_drifters(
    session: Session, *, limit: int, cursor: str | None, grace_s: float
) -> tuple[list[DrifterOut], str | None]:
    """A page of the fleet; a drifter is overdue ``grace_s`` seconds after its due time."""
    rows, nxt = DRIFTER_ORDER.page(session, select(Drifter), limit=limit, cursor=cursor)
    return [DrifterOut.from_row(r, grace_s) for r in rows], nxt
