"""``/rejected-logs``: uploads refused for their content, kept verbatim with their problem, for
operators to read and to reprocess after a fix."""

from __future__ import annotations

from functools import partial
from typing import Annotated

import anyio
from fastapi import APIRouter, Depends, Path, Query, Request, Response

from service.api.deps import ReadSessionDep, ServicesDep, require
from service.api.pagination import page
from service.api.problems import problem_responses
from service.api.routes.logs import created
from service.api.routes.params import DEFAULT_PAGE, Cursor, Limit
from service.api.schemas import Page
from service.schemas import LogOut, RejectedLogDetail, RejectedLogOut
from service.storage import rejected as stored
from service.storage.tables import RejectedStatus

router = APIRouter(tags=["rejected logs"])
read = [Depends(require("operator", "admin"))]
RejectedIdPath = Annotated[int, Path(ge=1, description="rejected log identifier")]


@router.get(
    "/rejected-logs", response_model=Page[RejectedLogOut], dependencies=read, responses=problem_responses(422),
)
def list_rejected(
    request: Request, response: Response, session: ReadSessionDep,
    drifter_id: Annotated[str | None, Query(max_length=128, description="only this drifter's")] = None,
    status: Annotated[RejectedStatus | None, Query(description="only those with this status")] = None,
    limit: Limit = DEFAULT_PAGE, cursor: Cursor = None,
) -> Page[RejectedLogOut]:
    """Uploads refused for their content (oldest first), with the problem each drifter was
    answered; ``status=rejected`` for those not reprocessed successfully yet."""
    rows, nxt = stored.list_rejected(session, drifter_id=drifter_id, status=status, limit=limit, cursor=cursor)
    return page(request, response, [RejectedLogOut.from_row(r) for r in rows], nxt)


@router.get(
    "/rejected-logs/{rejected_id}", response_model=RejectedLogDetail, dependencies=read,
    responses=problem_responses(404, 422),
)
def get_rejected(rejected_id: RejectedIdPath, session: ReadSessionDep) -> RejectedLogDetail:
    """One rejected upload, with its body verbatim."""
    return RejectedLogDetail.from_row(stored.get_rejected(session, rejected_id))


@router.post(
    "/rejected-logs/{rejected_id}/reprocess", status_code=201, response_model=LogOut,
    dependencies=[Depends(require("operator", "admin"))],  # as every reprocessing (docs/operations.md)
    responses={201: {"description": "stored as a log and localized; its URL in Location"},
               **problem_responses(404, 409, 422, 503)},
)
async def reprocess(rejected_id: RejectedIdPath, services: ServicesDep) -> Response:
    """Ingest a rejected upload again after a fix (a raised limit, a parser fix, or a log that
    was ahead of the drifter's clock and no longer is). Answers as an upload would; the rejected
    log becomes ``accepted`` once stored as a log, or keeps its new problem."""
    result = await anyio.to_thread.run_sync(
        partial(services.reprocess_rejected, rejected_id), limiter=services.limiter
    )
    return created(result)
