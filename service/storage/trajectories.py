"""Stored tracks as a CF-1.10 trajectory NetCDF (:mod:`driftloc.trajectory_nc`): the points of
one or several logs of a drifter rebuilt into :class:`~driftloc.hmm.Track` objects, one per log
(a ragged file of several trajectories for a drifter's stitched track), with the provenance of
the models that localized them.

What the service does not store stays out of the file: per-point regions (only the region of
the last point is stored, so the file has no ``region`` variable) and the credible region's cell
count."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from driftloc.declination import Declination
from driftloc.errors import ModelError
from driftloc.hmm import Credible, Regions, Track
from driftloc.model import read_meta
from driftloc.trajectory_nc import TrajectoryMetadata, trajectory_netcdf
from service.errors import NotFound
from service.storage.tables import Log, ModelRecord, Region
from service.storage.tracks import Points

#: the credible level of the stored ``credible_area_km2`` (what ingest localizes with:
#: :func:`driftloc.hmm.localize`'s default)
CREDIBLE_LEVEL = 0.9


class NoTrackPoints(NotFound):
    slug, title = "no-track-points", "No localized points"


def split_by_log(points: Points) -> list[tuple[str, np.ndarray]]:
    """``(log_id, indices)`` of each log's points in ``points``, logs in the order of their
    first point, each log's indices in time order."""
    ids, first, inverse = np.unique(points.log_ids.astype(str), return_index=True, return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    bounds = np.cumsum(np.bincount(inverse, minlength=ids.size))[:-1]
    groups = dict(zip(ids.tolist(), np.split(order, bounds), strict=True))
    return [(str(ids[k]), groups[str(ids[k])]) for k in np.argsort(first, kind="stable")]


def _has_end_fix(raw: str) -> bool:
    try:
        doc = json.loads(raw)
    except ValueError:
        return False
    return isinstance(doc, dict) and doc.get("end") is not None


def _metadata(session: Session, drifter_id: str, model_ids: Sequence[str | None]) -> TrajectoryMetadata:
    """ACDD metadata naming the models of the logs (all of them, space-separated, when the logs
    were localized with several); the ROMS source from each model's artifact, when it is still
    on disk."""
    wanted = list(dict.fromkeys(m for m in model_ids if m is not None))
    records = {r.id: r for r in session.scalars(select(ModelRecord).where(ModelRecord.id.in_(wanted)))}
    found = [records[m] for m in wanted if m in records]
    sources: list[tuple[str, str | None]] = []
    for r in found:
        try:
            meta, _, _ = read_meta(r.artifact_path)
            sources.append((meta.source, meta.source_sha256))
        except ModelError:
            pass
    depths = {float(r.depth) for r in found}
    return TrajectoryMetadata(
        model_id=" ".join(r.id for r in found) or None,
        model_name=", ".join(dict.fromkeys(r.name for r in found)) or None,
        roms_source=", ".join(dict.fromkeys(s for s, _ in sources)) or None,
        roms_source_sha256=sources[0][1] if len(sources) == 1 else None,
        depth_m=depths.pop() if len(depths) == 1 else None,
        drifter_id=drifter_id,
    )


def _regions(region: Region) -> Regions:
    """The stored flow regions of a log: the last point's label and the attractor probabilities."""
    labels = tuple(region.absorption)
    absorption = np.array([region.absorption[k] for k in labels], dtype=np.float64) if labels else None
    return Regions(final=region.label, attractors=labels, absorption=absorption)


def stored_tracks(
    session: Session, drifter_id: str, points: Points
) -> tuple[list[Track], list[bool], TrajectoryMetadata]:
    """The tracks of ``points`` (read by :func:`service.storage.tracks.read_track`), one per log,
    whether each log had an end fix, and the file's metadata."""
    parts = split_by_log(points)
    rows = {
        r.log_id: r
        for r in session.scalars(
            select(Log).where(Log.drifter_id == drifter_id, Log.log_id.in_([log_id for log_id, _ in parts]))
        )
    }
    regions = {
        g.log_pk: g for g in session.scalars(select(Region).where(Region.log_pk.in_([r.id for r in rows.values()])))
    }
    tracks = []
    for log_id, idx in parts:
        row = rows[log_id]
        region = regions.get(row.id)
        tracks.append(
            Track(
                log_id=log_id,
                times=points.times[idx].astype("datetime64[s]"),
                cells=points.cells[idx],
                lon=points.lon[idx],
                lat=points.lat[idx],
                posterior=points.posterior[idx],
                log_probability=float(row.log_probability) if row.log_probability is not None else float("nan"),
                log_likelihood=float("nan"),  # not stored
                credible=Credible(
                    level=CREDIBLE_LEVEL,
                    area_km2=points.credible_area_km2[idx],
                    n_cells=np.full(idx.size, -1, dtype=np.int64),  # not stored
                ),
                warnings=tuple(row.warnings or ()),
                regions=None if region is None else _regions(region),
                declination=None
                if row.declination_deg is None
                else Declination(deg=float(row.declination_deg), model=row.wmm_model or ""),
            )
        )
    end_fix = [_has_end_fix(rows[log_id].raw) for log_id, _ in parts]
    meta = _metadata(session, drifter_id, [rows[log_id].model_id for log_id, _ in parts])
    declinations = {None if t.declination is None else t.declination.deg for t in tracks}
    if len(declinations) == 1:  # one declination for the whole file (each track's is in its own attribute)
        meta = replace(meta, declination_deg=declinations.pop())
    return tracks, end_fix, meta


def trajectory_file(session: Session, drifter_id: str, points: Points) -> bytes:
    """The CF trajectory NetCDF of ``points`` (several logs: a ragged file, one trajectory per
    log); :class:`NoTrackPoints` when there is none to write."""
    if len(points) == 0:
        raise NoTrackPoints(
            f"drifter {drifter_id!r} has no localized points here (not processed yet, or none in the time range)"
        )
    tracks, end_fix, metadata = stored_tracks(session, drifter_id, points)
    return trajectory_netcdf(tracks, end_fix=end_fix, metadata=metadata)
