"""The fleet's drifters as stored: the id rule, one drifter, and the fleet page by page (rows;
the API's views are :class:`service.schemas.DrifterOut`)."""

from __future__ import annotations

import re

from sqlalchemy import select
from sqlalchemy.orm import Session

from driftloc.log import LOG_ID_MAX_LENGTH, LOG_ID_PATTERN
from service.errors import DrifterNotFound, InvalidInput
from service.storage.pagination import Keyset, parse_str
from service.storage.tables import Drifter

DRIFTER_ORDER = Keyset(columns=(Drifter.id,), parsers=(parse_str,))
_ID_RE = re.compile(LOG_ID_PATTERN)


def check_drifter_id(drifter_id: str) -> None:
    """:class:`InvalidInput` unless ``drifter_id`` is a valid drifter id (the rule of log ids:
    1 to ``LOG_ID_MAX_LENGTH`` letters, digits, '.', '_' or '-')."""
    if not (0 < len(drifter_id) <= LOG_ID_MAX_LENGTH and _ID_RE.match(drifter_id)):
        raise InvalidInput(
            f"drifter id {drifter_id[:LOG_ID_MAX_LENGTH]!r} must be 1-{LOG_ID_MAX_LENGTH} "
            "letters, digits, '.', '_' or '-', starting with a letter or digit"
        )


def get_drifter(session: Session, drifter_id: str) -> Drifter:
    row = session.get(Drifter, drifter_id)
    if row is None:
        raise DrifterNotFound(f"no drifter {drifter_id!r} has posted a log")
    return row


def list_drifters(session: Session, *, limit: int, cursor: str | None) -> tuple[list[Drifter], str | None]:
    """One page of the fleet by id, and the cursor of the next (``None``: the last page)."""
    return DRIFTER_ORDER.page(session, select(Drifter), limit=limit, cursor=cursor)
