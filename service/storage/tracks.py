"""Stored tracks: a localized track's points packed into one ``tracks`` row per log
(:class:`~service.storage.tables.TrackRecord`), read back as columns (one log, or stitched over
all of a drifter's logs). :mod:`service.api.tracks` renders them.

The packing: each column is the raw bytes of a little-endian numpy array (``<i8`` microseconds
since the Unix epoch for times, ``<f8`` for coordinates, posteriors and areas, ``<i4`` for
cells), so every float reads back bit for bit and times to the microsecond on every backend."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from driftloc.hmm import Track
from service.storage.tables import Log, LogStatus, TrackRecord

#: dtype of each packed column of ``tracks``
DTYPES: dict[str, np.dtype[Any]] = {
    "times": np.dtype("<i8"), "lat": np.dtype("<f8"), "lon": np.dtype("<f8"), "cells": np.dtype("<i4"),
    "posterior": np.dtype("<f8"), "credible_area_km2": np.dtype("<f8"),
}
#: the columns of a ``tracks`` row besides ``log_pk``
TRACK_COLUMNS = ("n_points", "first_time", "last_time", *DTYPES)
_TRACKS = TrackRecord.__table__
_ADD_TRACK = insert(_TRACKS)
_EPOCH = np.datetime64(0, "us")


def utc(t: np.datetime64) -> datetime:
    """A numpy UTC time (any unit) as an aware datetime, to the microsecond."""
    return t.astype("datetime64[us]").item().replace(tzinfo=UTC)


def point_at(track: Track | Points, index: int) -> dict[str, Any]:
    """Point ``index`` of a localized or a stored track as the fields of
    :class:`service.schemas.PointOut`."""
    area = track.credible.area_km2 if isinstance(track, Track) else track.credible_area_km2
    return {
        "time": utc(track.times[index]), "lat": float(track.lat[index]), "lon": float(track.lon[index]),
        "cell": int(track.cells[index]), "posterior": float(track.posterior[index]),
        "credible_area_km2": float(area[index]),
    }


def track_values(track: Track) -> dict[str, Any]:
    """The ``tracks`` row of ``track`` (all of :data:`TRACK_COLUMNS`)."""
    micros = (track.times.astype("datetime64[us]") - _EPOCH).astype("<i8")
    columns = {
        "times": micros, "lat": track.lat, "lon": track.lon, "cells": track.cells,
        "posterior": track.posterior, "credible_area_km2": track.credible.area_km2,
    }
    return {
        "n_points": int(track.n_points),
        "first_time": utc(track.times[0]),
        "last_time": utc(track.times[-1]),
        **{name: np.ascontiguousarray(values, dtype=DTYPES[name]).tobytes() for name, values in columns.items()},
    }


def write_track(session: Session, log_pk: int, track: Track) -> None:
    """Insert ``track`` as the ``tracks`` row of log ``log_pk`` in the session's transaction
    (not committed)."""
    session.connection().execute(_ADD_TRACK, {"log_pk": log_pk, **track_values(track)})


@dataclass(frozen=True)
class Points:
    """Track points as columns, in time order: shapes ``(n,)``."""

    times: NDArray[np.datetime64]  #: datetime64[us], UTC
    lat: NDArray[np.float64]  #: degrees
    lon: NDArray[np.float64]  #: degrees
    cells: NDArray[np.int64]
    posterior: NDArray[np.float64]
    credible_area_km2: NDArray[np.float64]
    log_ids: NDArray[np.object_]  #: the log each point belongs to (str)

    def __len__(self) -> int:
        return int(self.times.size)

    def datetimes(self) -> list[datetime]:
        """The times as aware UTC datetimes."""
        return [t.replace(tzinfo=UTC) for t in self.times.tolist()]


def decode(rows: Sequence[Any], log_ids: Sequence[str]) -> Points:
    """The points of ``tracks`` rows (anything with their packed columns), concatenated in
    the order given; ``log_ids[i]`` labels the points of ``rows[i]``."""
    cols = {
        name: np.concatenate([np.frombuffer(getattr(r, name), dtype=dt) for r in rows]) if rows else np.empty(0, dt)
        for name, dt in DTYPES.items()
    }
    counts = [int(r.n_points) for r in rows]
    return Points(
        times=cols["times"].astype("datetime64[us]"),
        lat=cols["lat"].astype(np.float64), lon=cols["lon"].astype(np.float64),
        cells=cols["cells"].astype(np.int64),
        posterior=cols["posterior"].astype(np.float64),
        credible_area_km2=cols["credible_area_km2"].astype(np.float64),
        log_ids=np.repeat(np.array(list(log_ids), dtype=object), counts),
    )


def _select(points: Points, keep: NDArray[np.bool_] | NDArray[np.intp]) -> Points:
    return Points(*(getattr(points, name)[keep] for name in Points.__dataclass_fields__))


def read_track(
    session: Session,
    drifter_id: str,
    *,
    log_pk: int | None = None,
    since: datetime | None = None,
    until: datetime | None = None,
) -> Points:
    """Track points of a drifter's processed logs in time order (one log with ``log_pk``),
    optionally limited to ``since <= time <= until``.

    Over all logs, one position per time: where logs overlap in time (from their first to
    their last point, both included) the log stored later wins (:func:`latest_wins`), so two logs
    never interleave. One log's own track (``log_pk``) is always whole."""
    stmt = (
        select(TrackRecord, Log.log_id, Log.id)
        .join(Log, Log.id == TrackRecord.log_pk)
        .where(Log.drifter_id == drifter_id, Log.status == LogStatus.done)
    )
    if log_pk is not None:
        stmt = stmt.where(Log.id == log_pk)
    if since is not None:
        stmt = stmt.where(TrackRecord.last_time >= since)
    if until is not None:
        stmt = stmt.where(TrackRecord.first_time <= until)
    rows = session.execute(stmt.order_by(Log.start_time, Log.id)).all()
    points = decode([r[0] for r in rows], [r[1] for r in rows])
    pks = np.repeat(np.array([r[2] for r in rows], dtype=np.int64), [int(r[0].n_points) for r in rows])
    order = np.argsort(points.times, kind="stable")
    points, pks = _select(points, order), pks[order]
    if log_pk is None:
        keep = latest_wins(points.times, pks)
        points, pks = _select(points, keep), pks[keep]
    if since is not None or until is not None:
        keep = np.ones(len(points), dtype=bool)
        if since is not None:
            keep &= points.times >= np.datetime64(since.astimezone(UTC).replace(tzinfo=None), "us")
        if until is not None:
            keep &= points.times <= np.datetime64(until.astimezone(UTC).replace(tzinfo=None), "us")
        points = _select(points, keep)
    return points


def latest_wins(times: NDArray[np.datetime64], pks: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Which points to keep so that logs do not interleave: a point of log ``pk`` is dropped
    when its time lies within the span (first to last point, inclusive) of a log stored later
    (a larger ``pk``); shapes ``(n,)``, ``times`` sorted.

    Each log's span is painted over the sorted times in storage order, so every time ends up
    owned by the latest log covering it: one slice assignment per log, O(logs + points covered)
    (logs of one drifter rarely overlap, so each span covers little more than its own points)."""
    if times.size == 0:
        return np.ones(0, dtype=bool)
    logs, inverse = np.unique(pks, return_inverse=True)  # ascending: storage order
    first = np.full(logs.size, np.iinfo(np.int64).max, dtype=np.int64)
    last = np.full(logs.size, np.iinfo(np.int64).min, dtype=np.int64)
    micros = times.astype("datetime64[us]").astype(np.int64)
    np.minimum.at(first, inverse, micros)
    np.maximum.at(last, inverse, micros)
    lo = np.searchsorted(micros, first, side="left")
    hi = np.searchsorted(micros, last, side="right")
    owner = np.empty(times.size, dtype=np.int64)
    for k in range(logs.size):
        owner[lo[k]:hi[k]] = k
    return owner == inverse


def last_points(session: Session, log_pks: Sequence[int]) -> dict[int, dict[str, Any]]:
    """The last point of each stored track among ``log_pks`` (as :func:`point_at`)."""
    if not log_pks:
        return {}
    rows = session.execute(select(TrackRecord).where(TrackRecord.log_pk.in_(log_pks))).scalars()
    return {r.log_pk: point_at(decode([r], [""]), -1) for r in rows}
