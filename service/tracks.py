"""Stored tracks: write a localized track's points, read them back (one log, or stitched over
all of a drifter's logs) and render them as a GeoJSON trajectory (RFC 7946 Feature + OGC Moving
Features ``datetimes``) or CSV."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import BigInteger, Float, Integer, Text, bindparam, cast, func, insert, select, true
from sqlalchemy.dialects.postgresql import ARRAY, TIMESTAMP
from sqlalchemy.orm import Session
from sqlalchemy.sql import ColumnElement, FromClause
from sqlalchemy.sql.dml import Insert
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
_POINTS = TrackPoint.__table__
_SQLITE_INSERT = (
    f"INSERT INTO {_POINTS.name} ({', '.join(_WRITE_COLUMNS)}) VALUES ({', '.join('?' * len(_WRITE_COLUMNS))})"
)
#: PostgreSQL types of the point arrays (bound as array literals, see :func:`point_arrays`)
_ARRAY_TYPES = {
    "seq": ARRAY(Integer), "time": ARRAY(TIMESTAMP(timezone=True)), "lat": ARRAY(Float(53)),
    "lon": ARRAY(Float(53)), "cell": ARRAY(Integer), "posterior": ARRAY(Float(53)),
    "credible_area_km2": ARRAY(Float(53)),
}


def _times(track: Track) -> NDArray[np.str_]:
    """The track's times as ISO strings to the microsecond (UTC, no zone)."""
    return np.datetime_as_string(track.times.astype("datetime64[us]"), unit="us")


def _literal(values: Iterable[str]) -> str:
    return "{" + ",".join(values) + "}"


def point_arrays(track: Track) -> dict[str, str]:
    """The T + 1 points of ``track`` as PostgreSQL array literals, one bound parameter
    ``p_<column>`` per column of :func:`points_from_arrays`: floats at full precision
    (``repr`` round-trips), times as UTC."""
    return {
        "p_seq": _literal(map(str, range(track.n_points))),
        "p_time": _literal(f"{t}+00" for t in _times(track).tolist()),
        "p_lat": _literal(map(repr, track.lat.tolist())),
        "p_lon": _literal(map(repr, track.lon.tolist())),
        "p_cell": _literal(map(str, track.cells.tolist())),
        "p_posterior": _literal(map(repr, track.posterior.tolist())),
        "p_credible_area_km2": _literal(map(repr, track.credible_area_km2.tolist())),
    }


def points_from_arrays(source: FromClause, log_pk: ColumnElement[int]) -> Insert:
    """PostgreSQL: ``INSERT INTO track_points`` the points bound by :func:`point_arrays`, once
    per row of ``source`` with its ``log_pk`` (a bound value, or the id a data-modifying CTE
    returned: then the points are stored only if that statement wrote its row)."""
    arrays = func.unnest(
        *(cast(bindparam(f"p_{name}", type_=Text), type_) for name, type_ in _ARRAY_TYPES.items())
    ).table_valued(*_ARRAY_TYPES, name="points").render_derived()
    rows = select(log_pk, *(arrays.c[name] for name in _ARRAY_TYPES)).select_from(source).join(arrays, true())
    return insert(_POINTS).from_select(list(_WRITE_COLUMNS), rows)


_ONE = select(bindparam("log_pk", type_=BigInteger).label("log_pk")).subquery("one")
#: one log's points in one statement: the server parses the rows from 7 array literals
_PG_INSERT = points_from_arrays(_ONE, _ONE.c.log_pk)


def write_track(session: Session, log_pk: int, track: Track) -> None:
    """Insert the T + 1 points of ``track`` as ``track_points`` of log ``log_pk`` in the
    session's transaction (not committed).

    One upload stores about a hundred points, so this is the hot path of the fleet service:
    the rows go to the driver in one call (SQLite ``executemany``, PostgreSQL one ``INSERT ..
    SELECT unnest(..)`` of array literals) instead of through SQLAlchemy's per-row parameter
    processing. The values are what the ORM would bind: times as UTC (SQLite: naive UTC text in
    SQLAlchemy's DATETIME format, which :class:`service.db.UTCDateTime` reads back as aware
    UTC), floats at full precision (``repr`` round-trips)."""
    conn = session.connection()
    dialect = conn.dialect.name
    if dialect == "sqlite":
        n = track.n_points
        stamps = np.char.replace(_times(track), "T", " ").tolist()
        conn.connection.driver_connection.executemany(
            _SQLITE_INSERT,
            zip([log_pk] * n, range(n), stamps, track.lat.tolist(), track.lon.tolist(), track.cells.tolist(),
                track.posterior.tolist(), track.credible_area_km2.tolist(), strict=True),
        )
    elif dialect == "postgresql":
        conn.execute(_PG_INSERT, {"log_pk": log_pk, **point_arrays(track)})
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
