"""``/drifters``: the fleet, each drifter's last position and its stitched track."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Header, Query, Request, Response

from service.api import tracks
from service.api.deps import ReadSessionDep, ServicesDep, require
from service.api.pagination import page
from service.api.problems import problem_responses
from service.api.routes.params import DEFAULT_PAGE, Cursor, DrifterIdPath, Limit, Since, Until, as_utc
from service.api.schemas import Page, TrackFeature
from service.schemas import DrifterOut
from service.storage import drifters as stored
from service.storage.logs import track_holds, track_warnings
from service.storage.tracks import read_track

router = APIRouter(tags=["drifters"], dependencies=[Depends(require("operator", "admin"))])


@router.get("/drifters", response_model=Page[DrifterOut], responses=problem_responses(422))
def list_drifters(
    request: Request, response: Response, session: ReadSessionDep, services: ServicesDep,
    limit: Limit = DEFAULT_PAGE, cursor: Cursor = None,
) -> Page[DrifterOut]:
    """The fleet with each drifter's last known position, region and time, and whether it is
    overdue."""
    grace = services.settings.overdue_grace_s
    rows, nxt = stored.list_drifters(session, limit=limit, cursor=cursor)
    return page(request, response, [DrifterOut.from_row(r, grace) for r in rows], nxt)


@router.get(
    "/drifters/{drifter_id}", response_model=DrifterOut, responses=problem_responses(404, 422)
)
def get_drifter(drifter_id: DrifterIdPath, session: ReadSessionDep, services: ServicesDep) -> DrifterOut:
    """One drifter and its last known position."""
    return DrifterOut.from_row(stored.get_drifter(session, drifter_id), services.settings.overdue_grace_s)


@router.get(
    "/drifters/{drifter_id}/track",
    response_class=tracks.GeoJSONResponse,
    response_model=TrackFeature,
    responses={**tracks.TRACK_RESPONSES, **problem_responses(404, 406, 422)},
)
def get_track(
    drifter_id: DrifterIdPath,
    session: ReadSessionDep,
    since: Since = None,
    until: Until = None,
    format: Annotated[tracks.TrackFormat | None, Query(description="overrides Accept")] = None,
    accept: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> Response:
    """The drifter's track stitched over all its processed logs, in time order (as NetCDF: one
    trajectory per log, in a ragged array)."""
    fmt = tracks.negotiate(format, accept)
    stored.get_drifter(session, drifter_id)
    points = read_track(session, drifter_id, since=as_utc(since), until=as_utc(until))
    log_ids = points.log_ids.tolist()
    warnings = track_warnings(session, drifter_id, log_ids)
    holds = track_holds(session, drifter_id, log_ids)
    return tracks.track_response(session, drifter_id, points, fmt, warnings, name=drifter_id, holds=holds)
