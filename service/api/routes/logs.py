"""``/drifters/{id}/logs``: upload a compass log, read stored logs and their tracks."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Header, Query, Request, Response

from service.api import tracks
from service.api.deps import PrincipalDep, ReadSessionDep, ServicesDep, require
from service.api.pagination import page
from service.api.problems import problem_responses
from service.api.routes.params import DEFAULT_PAGE, Cursor, DrifterIdPath, Limit, LogIdPath
from service.api.schemas import Page, TrackFeature
from service.ingest.pipeline import IngestResult
from service.schemas import LogDetail, LogOut, log_outs
from service.storage import logs as stored
from service.storage.tracks import read_track

router = APIRouter(tags=["logs"])
read = [Depends(require("operator", "admin"))]

_LOG_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "the compass log (see driftloc.log.CompassLog)",
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/CompassLog"}}},
    }
}


@router.post(
    "/drifters/{drifter_id}/logs",
    status_code=201,
    response_model=LogOut,
    dependencies=[Depends(require("drifter", "admin"))],
    openapi_extra=_LOG_BODY,
    responses={
        201: {"description": "localized: the track summary; its URL in Location",
              "headers": {
                  "Location": {"schema": {"type": "string"}},
                  "Idempotent-Replayed": {
                      "description": "true when this is the stored answer to an earlier upload",
                      "schema": {"type": "string", "enum": ["true"]}},
              }},
        **problem_responses(409, 413, 422, 503),
        429: {**problem_responses(429)[429],
              "description": "too-many-uploads: the drifter key is past its upload rate "
              "(DRIFTLOC_UPLOAD_BURST, DRIFTLOC_UPLOAD_INTERVAL_S); the upload is kept as a rejected log",
              "headers": {"Retry-After": {"description": "seconds until the key may upload again",
                                          "schema": {"type": "integer"}}}},
    },
)
async def post_log(
    drifter_id: DrifterIdPath, request: Request, services: ServicesDep, principal: PrincipalDep,
) -> Response:
    """Localize a compass log and store it with its track.

    The model is the one whose region contains ``start``, whose depth equals ``depth_m`` and
    whose valid window contains ``start_time``. Without one the answer is 422 naming what is
    missing (``missing``: region, depth, date) and the log is stored as ``unmatched``. Posting
    the same ``log_id`` again with the same content returns the stored result; other content
    under the same ``log_id`` is 409. Needs the drifter's own key, or an admin key; a drifter
    key past its upload rate gets 429 with ``Retry-After`` (the upload kept as a rejected log).
    """
    raw = await request.body()
    return created(await services.upload_async(drifter_id, raw, principal=principal))


def created(result: IngestResult) -> Response:
    """201 with the stored log's ``LogOut`` and its ``Location`` (``Idempotent-Replayed`` when it
    is the stored answer of an earlier upload): the answer of an upload and of every reprocessing."""
    headers = {"Location": result.log.url}
    if result.replayed:
        headers["Idempotent-Replayed"] = "true"
    # LogOut is validated already: serialized once here, not validated again as response_model
    return Response(result.log.model_dump_json(), status_code=201, media_type="application/json", headers=headers)


@router.get(
    "/drifters/{drifter_id}/logs", response_model=Page[LogOut], dependencies=read,
    responses=problem_responses(404, 422),
)
def list_logs(
    drifter_id: DrifterIdPath, request: Request, response: Response, session: ReadSessionDep,
    limit: Limit = DEFAULT_PAGE, cursor: Cursor = None,
) -> Page[LogOut]:
    """The drifter's logs by start time, with status and result."""
    items, nxt = stored.list_logs(session, drifter_id, limit=limit, cursor=cursor)
    return page(request, response, log_outs(items), nxt)


@router.get(
    "/drifters/{drifter_id}/logs/{log_id}", response_model=LogDetail, dependencies=read,
    responses=problem_responses(404, 422),
)
def get_log(drifter_id: DrifterIdPath, log_id: LogIdPath, session: ReadSessionDep) -> LogDetail:
    """One stored log: status, result or problem, and the upload verbatim."""
    (log,) = stored.stored_logs(session, [stored.get_log_row(session, drifter_id, log_id)])
    return LogDetail.of(log)


@router.get(
    "/drifters/{drifter_id}/logs/{log_id}/track",
    response_class=tracks.GeoJSONResponse,
    response_model=TrackFeature,
    dependencies=read,
    responses={**tracks.TRACK_RESPONSES, **problem_responses(404, 406, 422)},
)
def get_log_track(
    drifter_id: DrifterIdPath,
    log_id: LogIdPath,
    session: ReadSessionDep,
    format: Annotated[tracks.TrackFormat | None, Query(description="overrides Accept")] = None,
    accept: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> Response:
    """The track of one log (empty until the log is processed; as NetCDF 404 until then)."""
    fmt = tracks.negotiate(format, accept)
    row = stored.get_log_row(session, drifter_id, log_id)
    warnings = [f"{row.log_id}: {w}" for w in row.warnings or ()]
    points = read_track(session, drifter_id, log_pk=row.id)
    held = row.held_from is not None or row.held_until is not None
    holds = {row.log_id: (row.start_time, row.held_from, row.held_until)} if held else None
    return tracks.track_response(
        session, drifter_id, points, fmt, warnings, name=f"{drifter_id}-{log_id}", holds=holds
    )
