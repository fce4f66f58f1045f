"""``/failed-logs``: the logs stored ``failed`` (the model rejected them, they were over the work
budget, or their processing kept crashing past the attempt bound), listed for operators, and their
reprocessing after a fix (``POST /drifters/{id}/logs/{log_id}/reprocess``), through the same
:func:`service.ingest.pipeline.reingest` as a rejected upload's."""

from __future__ import annotations

from functools import partial
from typing import Annotated

import anyio
from fastapi import APIRouter, Depends, Query, Request, Response

from service.api.deps import ReadSessionDep, ServicesDep, require
from service.api.pagination import page
from service.api.problems import problem_responses
from service.api.routes.logs import created
from service.api.routes.params import DEFAULT_PAGE, Cursor, DrifterIdPath, Limit, LogIdPath
from service.api.schemas import Page
from service.schemas import LogOut, log_outs
from service.storage import logs as stored

router = APIRouter(tags=["logs"])
operators = [Depends(require("operator", "admin"))]


@router.get("/failed-logs", response_model=Page[LogOut], dependencies=operators, responses=problem_responses(422))
def list_failed(
    request: Request,
    response: Response,
    session: ReadSessionDep,
    drifter_id: Annotated[str | None, Query(max_length=128, description="only this drifter's")] = None,
    limit: Limit = DEFAULT_PAGE,
    cursor: Cursor = None,
) -> Page[LogOut]:
    """The logs stored ``failed`` across the fleet (oldest first), each with its problem and
    ``attempts``: the ones to reprocess once their cause is fixed."""
    items, nxt = stored.list_failed(session, drifter_id=drifter_id, limit=limit, cursor=cursor)
    return page(request, response, log_outs(items), nxt)


@router.post(
    "/drifters/{drifter_id}/logs/{log_id}/reprocess",
    status_code=201,
    response_model=LogOut,
    dependencies=operators,
    responses={
        201: {"description": "processed again and localized; its URL in Location"},
        **problem_responses(404, 409, 422, 503),
    },
)
async def reprocess_failed(drifter_id: DrifterIdPath, log_id: LogIdPath, services: ServicesDep) -> Response:
    """Process a ``failed`` log again after a fix (a bug fixed, a raised
    ``DRIFTLOC_MAX_WORK_CELL_STEPS`` or attempt bound, a model that accepts it): its upload
    verbatim goes through the pipeline again with its attempts counted afresh. Answers as an
    upload would (201 with the track summary, or the new problem, stored with the log); 409
    ``log-not-failed`` for a log that is not failed."""
    result = await anyio.to_thread.run_sync(
        partial(services.reprocess_failed, drifter_id, log_id), limiter=services.limiter
    )
    return created(result)
