"""Stored tracks: write a localized track's points, read them back (one log, or stitched over
all of a drifter's logs) and render them as a GeoJSON trajectory (RFC 7946 Feature + OGC Moving
Features ``datetimes``) or CSV."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from enum import StrEnum
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.responses import JSONResponse, Response

from driftloc.hmm import Track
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


#: the columns of ``track_points`` in the order the bulk writers give them
_WRITE_COLUMNS = ("log_pk", "seq", "time", "lat", "lon", "cell", "posterior", "credible_area_km2")


def write_track(session: Session, log_pk: int, track: Track) -> None:
    """Insert the T + 1 points of ``track`` as ``track_points`` of log ``log_pk`` in the
    session's transaction (not committed).

    One upload stores about a hundred points, so this is the hot path of the fleet service:
    the rows go to the driver in one call (SQLite ``executemany``, PostgreSQL ``COPY``) instead
    of through SQLAlchemy's per-row parameter processing. The values are what the ORM would
    bind: times as UTC (SQLite: naive UTC text in SQLAlchemy's DATETIME format, which
    :class:`service.db.UTCDateTime` reads back as aware UTC), floats at full precision
    (``repr`` round-trips)."""
    n = track.n_points
    seq = range(n)
    cells, lat, lon = track.cells.tolist(), track.lat.tolist(), track.lon.tolist()
    post, area = track.posterior.tolist(), track.credible_area_km2.tolist()
    times = np.datetime_as_string(track.times.astype("datetime64[us]"), unit="us")
    conn = session.connection()
    dialect = conn.dialect.name
    raw = conn.connection.driver_connection
    if dialect == "sqlite":
        stamps = np.char.replace(times, "T", " ").tolist()
        raw.executemany(
            f"INSERT INTO {TrackPoint.__tablename__} ({', '.join(_WRITE_COLUMNS)}) VALUES ({', '.join('?' * len(_WRITE_COLUMNS))})",
            zip([log_pk] * n, seq, stamps, lat, lon, cells, post, area, strict=True),
        )
    elif dialect == "postgresql":
        stamps = [f"{t}+00" for t in times.tolist()]
        columns = ([str(log_pk)] * n, map(str, seq), stamps, map(repr, lat), map(repr, lon), map(str, cells),
                   map(repr, post), map(repr, area))
        text = "".join(f"{line}\n" for line in map("\t".join, zip(*columns, strict=True)))
        with raw.cursor() as cur, cur.copy(f"COPY {TrackPoint.__tablename__} ({', '.join(_WRITE_COLUMNS)}) FROM STDIN") as copy:
            copy.write(text)
    else:
        raise NotImplementedError(f"unsupported database backend {dialect!r}")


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
