"""Stored tracks: read (one log, or stitched over all of a drifter's logs) and render as a
GeoJSON trajectory (RFC 7946 Feature + OGC Moving Features ``datetimes``) or CSV."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.responses import JSONResponse, Response

from service.errors import NotAcceptable
from service.models import Log, LogStatus, TrackPoint

GEOJSON_MEDIA_TYPE = "application/geo+json"
CSV_MEDIA_TYPE = "text/csv"
CSV_COLUMNS = ("time", "lat", "lon", "cell", "posterior", "credible_area_km2", "log_id")


class TrackFormat(StrEnum):
    geojson = "geojson"
    csv = "csv"


@dataclass(frozen=True)
class StoredPoint:
    time: datetime
    lat: float
    lon: float
    cell: int
    posterior: float
    credible_area_km2: float
    log_id: str


_POINT_COLUMNS = (
    TrackPoint.time, TrackPoint.lat, TrackPoint.lon, TrackPoint.cell, TrackPoint.posterior,
    TrackPoint.credible_area_km2, Log.log_id,
)


def read_track(
    session: Session,
    drifter_id: str,
    *,
    log_pk: int | None = None,
    since: datetime | None = None,
    until: datetime | None = None,
) -> list[StoredPoint]:
    """Track points of a drifter's processed logs in time order (one log with ``log_pk``),
    optionally limited to ``since <= time <= until``."""
    stmt = (
        select(*_POINT_COLUMNS)
        .join(Log, Log.id == TrackPoint.log_pk)
        .where(Log.drifter_id == drifter_id, Log.status == LogStatus.done)
    )
    if log_pk is not None:
        stmt = stmt.where(Log.id == log_pk)
    if since is not None:
        stmt = stmt.where(TrackPoint.time >= since)
    if until is not None:
        stmt = stmt.where(TrackPoint.time <= until)
    stmt = stmt.order_by(TrackPoint.time, Log.start_time, Log.id, TrackPoint.seq)
    return [StoredPoint(*row) for row in session.execute(stmt)]


def _iso(t: datetime) -> str:
    return t.isoformat().replace("+00:00", "Z")


def to_geojson(drifter_id: str, points: Sequence[StoredPoint]) -> dict[str, Any]:
    coords = [[p.lon, p.lat] for p in points]
    if len(coords) >= 2:
        geometry: dict[str, Any] | None = {"type": "LineString", "coordinates": coords}
    elif coords:
        geometry = {"type": "Point", "coordinates": coords[0]}
    else:
        geometry = None
    return {
        "type": "Feature",
        "geometry": geometry,
        "properties": {
            "drifter_id": drifter_id,
            "datetimes": [_iso(p.time) for p in points],
            "log_ids": [p.log_id for p in points],
            "cells": [p.cell for p in points],
            "posterior": [p.posterior for p in points],
            "credible_area_km2": [p.credible_area_km2 for p in points],
        },
    }


def to_csv(points: Sequence[StoredPoint]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for p in points:
        w.writerow((_iso(p.time), repr(p.lat), repr(p.lon), p.cell, repr(p.posterior),
                    repr(p.credible_area_km2), p.log_id))
    return buf.getvalue()


_ACCEPTABLE: dict[str, TrackFormat] = {
    GEOJSON_MEDIA_TYPE: TrackFormat.geojson,
    "application/json": TrackFormat.geojson,
    "application/*": TrackFormat.geojson,
    "*/*": TrackFormat.geojson,
    CSV_MEDIA_TYPE: TrackFormat.csv,
    "text/*": TrackFormat.csv,
}


def negotiate(fmt: TrackFormat | None, accept: str | None) -> TrackFormat:
    """The explicit ``format`` if given, else the best ``Accept`` match (GeoJSON by default);
    :class:`NotAcceptable` if the client accepts neither GeoJSON nor CSV."""
    if fmt is not None:
        return fmt
    if not accept or not accept.strip():
        return TrackFormat.geojson
    best: tuple[float, int, TrackFormat] | None = None
    for pos, item in enumerate(accept.split(",")):
        media, *params = (part.strip() for part in item.split(";"))
        q = 1.0
        for param in params:
            name, _, value = param.partition("=")
            if name.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        choice = _ACCEPTABLE.get(media.lower())
        if choice is not None and q > 0 and (best is None or (q, -pos) > best[:2]):
            best = (q, -pos, choice)
    if best is None:
        raise NotAcceptable(
            f"cannot produce any of {accept!r}; available: {GEOJSON_MEDIA_TYPE}, {CSV_MEDIA_TYPE}"
        )
    return best[2]


class GeoJSONResponse(JSONResponse):
    media_type = GEOJSON_MEDIA_TYPE


def track_response(drifter_id: str, points: Sequence[StoredPoint], fmt: TrackFormat) -> Response:
    headers = {"Vary": "Accept"}
    if fmt is TrackFormat.csv:
        return Response(to_csv(points), media_type=CSV_MEDIA_TYPE, headers=headers)
    return GeoJSONResponse(to_geojson(drifter_id, points), headers=headers)


#: OpenAPI ``responses`` entry of the track endpoints
TRACK_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "description": "the track as GeoJSON (default) or CSV",
        "content": {CSV_MEDIA_TYPE: {"schema": {"type": "string"}}},
        "headers": {"Vary": {"schema": {"type": "string"}}},
    }
}
