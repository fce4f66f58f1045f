"""Localized tracks as a CF-1.10 discrete-sampling-geometry trajectory NetCDF (with ACDD-1.3
discovery metadata): the format drifter data centres, OpenDrift's ``trajan`` and most
oceanographic tools read.

One file holds one or several tracks (e.g. all logs of a drifter) as a *contiguous ragged array*
(CF 9.3.3): dimension ``trajectory`` (one per track) and ``index`` (all points, track after
track); ``rowSize(trajectory)`` with ``sample_dimension = "index"`` counts each track's points.
Variables (``index`` is the dimension of the points):

- ``trajectory(trajectory, id_strlen)``: the log id, characters, ``cf_role = "trajectory_id"``
- ``rowSize(trajectory)``: points of each track, int32
- ``time``: UTC, float64 seconds since 1970-01-01
- ``lat``, ``lon``: degrees north / east of the centre of the track's model cell, float64
- ``depth``: drift depth in m, positive down (only when the metadata give it)
- ``cell``: the model water cell, int32 (an auxiliary coordinate: the HMM's state)
- ``posterior``: posterior probability of the track's cell (1)
- ``credible_area``: area of the smallest region holding the credible level of the
  posterior, km2 (``credible_level`` attribute, 0.9 by default)
- ``credible_radius``: radius of the disc of that area, ``sqrt(credible_area / pi)``, km
- ``region``: the cell's flow region, an int16 CF flag (``flag_values``/``flag_meanings``);
  absent when no track has region labels
- ``position_qc``: 1 = fixed (a GPS fix of the log), 8 = estimated, int8 CF flag

The track-level numbers of the GeoJSON (``log_probability``, ``log_likelihood``, the attractor
probabilities) are not in the file: trajan accepts only the count variable along
``trajectory``. Each track's warnings and the declination applied to its readings (with the
World Magnetic Model release) are global attributes, one line per track
(:func:`track_provenance`).

Every data variable names ``time [depth] cell`` in its ``coordinates`` attribute; ``lat``/``lon``
(with ``standard_name``, ``units`` and ``axis``) are left out of it so xarray keeps them data
variables, which trajan needs (below); the CF 1.10 check stays clean. The region labels of driftloc (``B_1``, ``B(1)``, ``B(1,2)``) are not legal
flag meanings (CF allows only letters, digits and ``_ - . + @``), so ``flag_meanings`` spells
them out (``attractor_B_1``, ``domain_of_B_1``, ``boundary_of_B_1_B_2``) and the attribute
``region_labels`` lists the labels themselves in ``flag_values`` order. The position flag
numbers follow Argo's reference table 2 (1 good, 8 estimated), as Argo marks interpolated
positions.

Readers: trajan 0.12 turns a contiguous ragged file into its own layout from the *data* variables
only; ``xr.open_dataset(path).traj`` works as written.

:func:`trajectory_netcdf` returns the file as bytes (what an HTTP endpoint sends);
:func:`write_trajectory_netcdf` writes it to a path, atomically. The file is netCDF classic
(64-bit offset), see :data:`FORMAT`.
"""

from __future__ import annotations

import errno
import hashlib
import math
import os
import re
import secrets
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import netCDF4
import numpy as np
from numpy.typing import NDArray

from driftloc.hmm import Track

if TYPE_CHECKING:  # pragma: no cover
    from driftloc.model import ModelMeta

TRAJECTORY_DIM = "trajectory"
#: trajan recognises a contiguous ragged array by this name of the sample dimension
OBS_DIM = "index"
QC_FIXED = 1
QC_ESTIMATED = 8
#: no region (a track localized without the model's analysis)
REGION_FILL = -1
TIME_UNITS = "seconds since 1970-01-01 00:00:00"
CONVENTIONS = "CF-1.10, ACDD-1.3"
#: netCDF classic (64-bit offsets): every tool reads it, and a log of a few points is ~6 kB where
#: a NetCDF-4/HDF5 file carries ~40 kB of HDF5 structure (zlib pays off only past ~1,500
#: points; uncompressed, a point takes 55 bytes). All types written here exist in it.
FORMAT = "NETCDF3_64BIT_OFFSET"
#: the table holding every standard_name written here (time, latitude, longitude, depth,
#: status_flag); compliance-checker ships v93, so it checks against it without a download
STANDARD_NAME_VOCABULARY = "CF Standard Name Table v93"
#: flag_meanings words may hold only these characters (CF 1.10 section 3.5)
_FLAG_WORD = re.compile(r"[^A-Za-z0-9_.+@-]+")
_ATTRACTOR = re.compile(r"^B_(\d+)$")
_GROUP = re.compile(r"^B\(((?:\d+|out)(?:,(?:\d+|out))*)\)$")


@dataclass(frozen=True)
class TrajectoryMetadata:
    """Provenance and discovery metadata of a trajectory file (ACDD-1.3 global attributes).

    Attributes:
        model_id, model_name: the driftloc model the tracks were localized with.
        roms_source, roms_source_sha256: the ROMS file the model was built from.
        depth_m: drift depth in metres, positive down (the ``depth`` coordinate); ``None``
            leaves the vertical coordinate out.
        declination_deg: magnetic declination applied to the compass readings, degrees east;
            ``None`` = none applied (the readings were used as logged).
        drifter_id: the drifter whose logs the file holds, if known.
        title: ACDD ``title``; default from the drifter or the log ids.
        creator_name, creator_email, creator_url, creator_type, institution, project,
        license: ACDD attributes, written when given.
        created: ``date_created`` (default: now, UTC).
    """

    model_id: str | None = None
    model_name: str | None = None
    roms_source: str | None = None
    roms_source_sha256: str | None = None
    depth_m: float | None = None
    declination_deg: float | None = None
    drifter_id: str | None = None
    title: str | None = None
    creator_name: str = "driftloc"
    creator_email: str | None = None
    creator_url: str | None = None
    creator_type: str | None = None
    institution: str | None = None
    project: str | None = None
    license: str | None = None
    created: datetime | None = None

    @classmethod
    def from_model(cls, meta: ModelMeta, **fields: Any) -> TrajectoryMetadata:
        """Metadata naming the model ``meta`` (id, name, ROMS source and its sha256, depth);
        ``fields`` set or override the others."""
        base: dict[str, Any] = {
            "model_id": meta.model_id,
            "model_name": meta.name,
            "roms_source": meta.source,
            "roms_source_sha256": meta.source_sha256,
            "depth_m": float(meta.depth),
        }
        return cls(**{**base, **fields})


def software_version() -> str:
    """The installed driftloc's version (package metadata), else ``driftloc.__version__``."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("driftloc")
    except PackageNotFoundError:  # a checkout on sys.path without an install
        import driftloc

        return driftloc.__version__


def credible_radius_km(area_km2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Radius in km of the disc whose area is ``area_km2`` (km2): ``sqrt(area / pi)``; any shape."""
    return np.sqrt(np.asarray(area_km2, dtype=np.float64) / math.pi)


def position_qc(n_points: int, end_fix: bool) -> NDArray[np.int8]:
    """``(n_points,)`` int8 position flags: :data:`QC_FIXED` at the start fix (every log has
    one) and at the last point when the log had an end fix, :data:`QC_ESTIMATED` elsewhere."""
    if n_points < 1:
        raise ValueError("a track has at least one point")
    qc = np.full(n_points, QC_ESTIMATED, dtype=np.int8)
    qc[0] = QC_FIXED
    if end_fix:
        qc[-1] = QC_FIXED
    return qc


def region_flag_meaning(label: str) -> str:
    """The CF ``flag_meanings`` word for a driftloc region label: ``B_1`` -> ``attractor_B_1``,
    ``B(2)`` -> ``domain_of_B_2``, ``B(1,2)`` -> ``boundary_of_B_1_B_2``, ``B(out)`` ->
    ``domain_of_outside`` (cells that leave the domain), ``B(1,out)`` -> ``boundary_of_B_1_outside``;
    any other label (``outside``: a point after the track left) with
    the characters CF does not allow replaced by ``_``."""
    m = _ATTRACTOR.match(label)
    if m:
        return f"attractor_B_{m.group(1)}"
    m = _GROUP.match(label)
    if m:
        parts = m.group(1).split(",")
        kind = "domain_of" if len(parts) == 1 else "boundary_of"
        return kind + "".join("_outside" if p == "out" else f"_B_{p}" for p in parts)
    return _FLAG_WORD.sub("_", label).strip("_") or "unnamed"


def _region_order(label: str) -> tuple[int, tuple[int, ...], str]:
    m = _ATTRACTOR.match(label)
    if m:
        return (0, (int(m.group(1)),), label)
    m = _GROUP.match(label)
    if m:
        parts = tuple(10**9 if p == "out" else int(p) for p in m.group(1).split(","))  # "out" after the attractors
        return (1 + (len(parts) > 1), parts, label)
    return (3, (), label)


def region_codes(tracks: Sequence[Track]) -> tuple[tuple[str, ...], list[NDArray[np.int16]]]:
    """The region labels found in ``tracks`` (attractors, then domains, then boundaries, by
    attractor number) and each track's ``(n_points,)`` int16 codes into them
    (:data:`REGION_FILL` for a track without labels)."""
    labels = sorted({r for t in tracks for r in _labels(t) or ()}, key=_region_order)
    if len(labels) > np.iinfo(np.int16).max:
        raise ValueError(f"{len(labels)} distinct regions do not fit a 16-bit flag")
    bad = [r for r in labels if not r or any(c.isspace() for c in r)]
    if bad:
        raise ValueError(f"region labels must be non-empty and without blanks: {bad!r}")
    index = {r: i for i, r in enumerate(labels)}
    codes = [
        np.full(t.n_points, REGION_FILL, dtype=np.int16)
        if (per_point := _labels(t)) is None
        else np.fromiter((index[r] for r in per_point), dtype=np.int16, count=t.n_points)
        for t in tracks
    ]
    return tuple(labels), codes


def _flag_meanings(labels: Sequence[str]) -> str:
    words: list[str] = []
    for label in labels:
        word = region_flag_meaning(label)
        while word in words:  # only labels outside driftloc's patterns can collide
            word += "_"
        words.append(word)
    return " ".join(words)


def _check(tracks: Track | Sequence[Track], end_fix: bool | Sequence[bool]) -> tuple[list[Track], list[bool]]:
    items = [tracks] if isinstance(tracks, Track) else list(tracks)
    if not items:
        raise ValueError("no track to write")
    fixes = [bool(end_fix)] * len(items) if isinstance(end_fix, bool | np.bool_) else [bool(f) for f in end_fix]
    if len(fixes) != len(items):
        raise ValueError(f"end_fix has {len(fixes)} entries for {len(items)} tracks")
    seen: set[str] = set()
    for t in items:
        n = t.n_points
        if n < 1:
            raise ValueError(f"track {t.log_id!r} has no points")
        columns = {"times": t.times, "lon": t.lon, "lat": t.lat, "posterior": t.posterior}
        for name, values in (columns | {"credible_area_km2": t.credible.area_km2}).items():
            if np.shape(values) != (n,):
                raise ValueError(f"track {t.log_id!r}: {name} has shape {np.shape(values)}, expected ({n},)")
        per_point = _labels(t)
        if per_point is not None and len(per_point) != n:
            raise ValueError(f"track {t.log_id!r}: {len(per_point)} region labels for {n} points")
        if not (np.all(np.isfinite(t.lat)) and np.all(np.isfinite(t.lon))):
            raise ValueError(f"track {t.log_id!r} has a non-finite position")
        times = np.asarray(t.times, dtype="datetime64[s]")
        if np.any(np.isnat(times)) or np.any(np.diff(times.astype(np.int64)) <= 0):
            raise ValueError(f"track {t.log_id!r}: times must be set and strictly increasing")
        if int(np.max(t.cells)) > np.iinfo(np.int32).max or int(np.min(t.cells)) < -1:
            raise ValueError(f"track {t.log_id!r}: cell indices outside -1 .. 2^31 - 1")
        if t.log_id in seen:
            raise ValueError(f"log {t.log_id!r} appears twice; a trajectory id must be unique")
        seen.add(t.log_id)
    levels = {float(t.credible.level) for t in items}
    if len(levels) != 1:
        raise ValueError(f"tracks have different credible levels {sorted(levels)}; write them to separate files")
    return items, fixes


def _labels(track: Track) -> tuple[str, ...] | None:
    """The per-point region labels of a track, ``None`` when it has none."""
    return None if track.regions is None else track.regions.labels


def _iso(seconds: float) -> str:
    return datetime.fromtimestamp(seconds, UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _seconds(x: float) -> str:
    return f"{int(x)}" if float(x).is_integer() else f"{x:g}"


def _bounds_wkt(lat0: float, lat1: float, lon0: float, lon1: float) -> str:
    """ACDD ``geospatial_bounds`` in EPSG:4326 axis order (latitude, longitude)."""
    if lat0 == lat1 and lon0 == lon1:
        return f"POINT ({lat0!r} {lon0!r})"
    if lat0 == lat1 or lon0 == lon1:
        return f"LINESTRING ({lat0!r} {lon0!r}, {lat1!r} {lon1!r})"
    ring = [(lat0, lon0), (lat0, lon1), (lat1, lon1), (lat1, lon0), (lat0, lon0)]
    return "POLYGON ((" + ", ".join(f"{a!r} {b!r}" for a, b in ring) + "))"


def track_provenance(tracks: Sequence[Track]) -> dict[str, str]:
    """Global attributes of what each track says about itself (one line per track, ``log_id:``
    first): ``track_warnings`` (its :attr:`~driftloc.hmm.Track.warnings`: end fix unreachable or
    very unlikely, start moved to water, log past its model's time; ``"none"`` when no track
    has any), ``magnetic_declination_per_track`` (the declination applied to its readings and the
    World Magnetic Model release, or ``none (true north)``) and, when any declination was applied,
    ``magnetic_model`` (the WMM releases used)."""
    warnings = [f"{t.log_id}: {w}" for t in tracks for w in t.warnings]
    per_track = [
        f"{t.log_id}: "
        + (
            "none (true north)"
            if t.declination is None
            else f"{t.declination.deg:g} degrees east ({t.declination.model or 'model unknown'})"
        )
        for t in tracks
    ]
    attrs = {"track_warnings": "\n".join(warnings) or "none", "magnetic_declination_per_track": "\n".join(per_track)}
    models = sorted({t.declination.model for t in tracks if t.declination is not None and t.declination.model})
    if models:
        attrs["magnetic_model"] = ", ".join(models)
    return attrs


def _global_attributes(
    tracks: Sequence[Track],
    time_s: NDArray[np.float64],
    lat: NDArray[np.float64],
    lon: NDArray[np.float64],
    meta: TrajectoryMetadata,
) -> dict[str, Any]:
    version = software_version()
    created = (meta.created or datetime.now(UTC)).astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    ids = [t.log_id for t in tracks]
    who = (
        f"drifter {meta.drifter_id}"
        if meta.drifter_id
        else ("log " + ", ".join(ids[:3]) + (" ..." if len(ids) > 3 else ""))
    )
    level = f"{float(tracks[0].credible.level):g}"
    steps = {float(s) for t in tracks for s in np.diff(np.asarray(t.times, dtype="datetime64[s]").astype(np.int64))}
    digest = hashlib.sha256("\n".join([meta.model_id or "", *ids]).encode()).hexdigest()[:16]
    attrs: dict[str, Any] = {
        "Conventions": CONVENTIONS,
        "featureType": "trajectory",
        "cdm_data_type": "Trajectory",
        "title": meta.title or f"driftloc track of {who}",
        "summary": (
            "Most likely track of a passive underwater drifter estimated by driftloc from its compass log and "
            "ROMS ocean-current forecasts: the Viterbi path of a hidden Markov model over a generalized-cell-"
            "mapping Markov chain of the currents. Each point carries the posterior probability of its model "
            f"cell, the area of the smallest {level} credible region and the radius of the disc of that area, "
            "the long-term flow region of the cell (attractor, domain of attraction or boundary region) and "
            "a position flag (fixed at a GPS fix of the log, estimated elsewhere)."
        ),
        "keywords": "drifter, float, trajectory, Lagrangian, ocean currents, ROMS, compass, hidden Markov model, "
        "Viterbi, localization",
        "id": f"driftloc-{digest}",
        "source": f"driftloc {version} localization of compass logs",
        "history": f"{created} created by driftloc {version}",
        "processing_level": "model-derived estimate (hidden Markov model, Viterbi path)",
        "comment": "Positions are centres of the model's water cells; see position_qc for those at GPS fixes.",
        "date_created": created,
        "creator_name": meta.creator_name,
        "standard_name_vocabulary": STANDARD_NAME_VOCABULARY,
        "geospatial_lat_min": float(lat.min()),
        "geospatial_lat_max": float(lat.max()),
        "geospatial_lat_units": "degrees_north",
        "geospatial_lon_min": float(lon.min()),
        "geospatial_lon_max": float(lon.max()),
        "geospatial_lon_units": "degrees_east",
        "geospatial_bounds": _bounds_wkt(float(lat.min()), float(lat.max()), float(lon.min()), float(lon.max())),
        "geospatial_bounds_crs": "EPSG:4326",
        "time_coverage_start": _iso(float(time_s.min())),
        "time_coverage_end": _iso(float(time_s.max())),
        "time_coverage_duration": f"PT{_seconds(float(time_s.max() - time_s.min()))}S",
        "driftloc_version": version,
        "magnetic_declination_applied": "none"
        if meta.declination_deg is None
        else f"{meta.declination_deg:g} degrees east added to the compass bearings",
    }
    if len(steps) == 1:
        attrs["time_coverage_resolution"] = f"PT{_seconds(steps.pop())}S"
    if meta.depth_m is not None:
        attrs |= {
            "geospatial_vertical_min": float(meta.depth_m),
            "geospatial_vertical_max": float(meta.depth_m),
            "geospatial_vertical_units": "m",
            "geospatial_vertical_positive": "down",
            "geospatial_bounds_vertical_crs": "EPSG:5831",
        }
    if meta.declination_deg is not None:
        attrs["magnetic_declination_deg"] = float(meta.declination_deg)
    optional = {
        "model_id": meta.model_id,
        "model_name": meta.model_name,
        "roms_source": meta.roms_source,
        "roms_source_sha256": meta.roms_source_sha256,
        "drifter_id": meta.drifter_id,
        "creator_email": meta.creator_email,
        "creator_url": meta.creator_url,
        "creator_type": meta.creator_type,
        "institution": meta.institution,
        "project": meta.project,
        "license": meta.license,
    }
    attrs |= {k: v for k, v in optional.items() if v is not None}
    attrs |= track_provenance(tracks)
    return attrs


def _variable(ds: netCDF4.Dataset, name: str, dtype: Any, dims: tuple[str, ...], data: Any, **attrs: Any) -> None:
    fill = attrs.pop("_FillValue", None)
    var = ds.createVariable(name, dtype, dims, fill_value=fill)
    var.setncatts(attrs)
    var[:] = data


def _fill(ds: netCDF4.Dataset, tracks: Sequence[Track], end_fix: Sequence[bool], meta: TrajectoryMetadata) -> None:
    counts = np.array([t.n_points for t in tracks], dtype=np.int32)
    time_s = np.concatenate([np.asarray(t.times, dtype="datetime64[s]").astype(np.int64) for t in tracks]).astype(
        np.float64
    )
    lat = np.concatenate([np.asarray(t.lat, dtype=np.float64) for t in tracks])
    lon = np.concatenate([np.asarray(t.lon, dtype=np.float64) for t in tracks])
    area = np.concatenate([np.asarray(t.credible.area_km2, dtype=np.float64) for t in tracks])
    labels, codes = region_codes(tracks)
    ds.setncatts(_global_attributes(tracks, time_s, lat, lon, meta))

    ids = [t.log_id.encode("utf-8") for t in tracks]
    width = max(len(i) for i in ids)
    ds.createDimension(TRAJECTORY_DIM, len(tracks))
    ds.createDimension(OBS_DIM, int(counts.sum()))
    ds.createDimension("id_strlen", width)
    _variable(
        ds,
        TRAJECTORY_DIM,
        "S1",
        (TRAJECTORY_DIM, "id_strlen"),
        netCDF4.stringtochar(np.array(ids, dtype=f"S{width}")),
        cf_role="trajectory_id",
        long_name="compass log identifier",
        _Encoding="utf-8",
    )
    _variable(
        ds,
        "rowSize",
        "i4",
        (TRAJECTORY_DIM,),
        counts,
        long_name="number of points of each trajectory",
        sample_dimension=OBS_DIM,
        coverage_content_type="auxiliaryInformation",
    )
    coords = "time" + (" depth" if meta.depth_m is not None else "") + " cell"
    obs = (OBS_DIM,)
    _variable(
        ds,
        "time",
        "f8",
        obs,
        time_s,
        standard_name="time",
        long_name="time of the point (UTC)",
        units=TIME_UNITS,
        calendar="standard",
        axis="T",
        coverage_content_type="coordinate",
    )
    _variable(
        ds,
        "lat",
        "f8",
        obs,
        lat,
        standard_name="latitude",
        long_name="latitude of the model cell centre",
        units="degrees_north",
        axis="Y",
        valid_min=-90.0,
        valid_max=90.0,
        coverage_content_type="coordinate",
    )
    _variable(
        ds,
        "lon",
        "f8",
        obs,
        lon,
        standard_name="longitude",
        long_name="longitude of the model cell centre",
        units="degrees_east",
        axis="X",
        valid_min=-180.0,
        valid_max=180.0,
        coverage_content_type="coordinate",
    )
    if meta.depth_m is not None:
        _variable(
            ds,
            "depth",
            "f8",
            obs,
            np.full(lat.size, float(meta.depth_m)),
            standard_name="depth",
            long_name="depth of the drift",
            units="m",
            positive="down",
            axis="Z",
            coverage_content_type="coordinate",
        )
    _variable(
        ds,
        "cell",
        "i4",
        obs,
        np.concatenate([np.asarray(t.cells) for t in tracks]).astype(np.int32),
        long_name="index of the model water cell of the track (see model_id); -1 once it has left the domain",
        units="1",
        coverage_content_type="coordinate",
    )
    level = float(tracks[0].credible.level)
    _variable(
        ds,
        "posterior",
        "f8",
        obs,
        np.concatenate([np.asarray(t.posterior, dtype=np.float64) for t in tracks]),
        long_name="posterior probability that the drifter is in the track's model cell",
        units="1",
        valid_min=0.0,
        valid_max=1.0,
        coordinates=coords,
        coverage_content_type="qualityInformation",
    )
    _variable(
        ds,
        "credible_area",
        "f8",
        obs,
        area,
        long_name=f"area of the smallest region holding {level:g} of the posterior probability",
        units="km2",
        valid_min=0.0,
        credible_level=level,
        coordinates=coords,
        coverage_content_type="qualityInformation",
    )
    _variable(
        ds,
        "credible_radius",
        "f8",
        obs,
        credible_radius_km(area),
        long_name=f"radius of the disc with the area of the {level:g} credible region",
        units="km",
        comment="sqrt(credible_area / pi): the radius of the equal-area disc, not a distance to the region's edge",
        valid_min=0.0,
        credible_level=level,
        coordinates=coords,
        coverage_content_type="qualityInformation",
    )
    if labels:
        _variable(
            ds,
            "region",
            "i2",
            obs,
            np.concatenate(codes),
            _FillValue=np.int16(REGION_FILL),
            long_name="long-term flow region of the model cell (attractor, domain of attraction, boundary)",
            flag_values=np.arange(len(labels), dtype=np.int16),
            flag_meanings=_flag_meanings(labels),
            region_labels=" ".join(labels),
            coordinates=coords,
            coverage_content_type="thematicClassification",
        )
    _variable(
        ds,
        "position_qc",
        "i1",
        obs,
        np.concatenate([position_qc(t.n_points, f) for t, f in zip(tracks, end_fix, strict=True)]),
        standard_name="status_flag",
        long_name="position flag: fixed at a GPS fix of the log, or estimated",
        flag_values=np.array([QC_FIXED, QC_ESTIMATED], dtype=np.int8),
        flag_meanings="fixed estimated",
        comment="numbers as Argo reference table 2 (1 good, 8 estimated). fixed: the start fix, and the "
        "surfacing fix when the log has one; lat/lon there are still the model cell the track takes, "
        "within about a cell of the fix. estimated: from the compass readings and the currents.",
        coordinates=coords,
        coverage_content_type="qualityInformation",
    )


def _create(path: Path, tracks: Sequence[Track], end_fix: Sequence[bool], meta: TrajectoryMetadata) -> None:
    """Write a new file at ``path`` (refusing to replace one). On disk, not in memory: netCDF's
    in-memory files come out padded (to 64 KiB for NetCDF-4)."""
    ds = netCDF4.Dataset(path, mode="w", clobber=False, format=FORMAT)
    try:
        _fill(ds, tracks, end_fix, meta)
    finally:
        ds.close()


def trajectory_netcdf(
    tracks: Track | Sequence[Track],
    *,
    end_fix: bool | Sequence[bool],
    metadata: TrajectoryMetadata | None = None,
) -> bytes:
    """The CF-1.10 trajectory NetCDF file of ``tracks`` as bytes (see the module docstring),
    made in a temporary directory.

    Args:
        tracks: one track or several (one trajectory each; log ids must be unique, and the
            tracks must share one credible level).
        end_fix: whether each track's log had an end (surfacing) fix; one bool for all.
        metadata: provenance and ACDD attributes (default: none but the creator "driftloc").

    Raises:
        ValueError: no tracks, mismatched lengths, a duplicate log id, non-increasing times,
            non-finite positions or different credible levels.
    """
    items, fixes = _check(tracks, end_fix)
    with tempfile.TemporaryDirectory(prefix="driftloc-nc-") as tmp:
        path = Path(tmp) / "trajectories.nc"
        _create(path, items, fixes, metadata or TrajectoryMetadata())
        return path.read_bytes()


def write_trajectory_netcdf(
    tracks: Track | Sequence[Track],
    path: str | os.PathLike[str],
    *,
    end_fix: bool | Sequence[bool],
    metadata: TrajectoryMetadata | None = None,
) -> Path:
    """Write the file of :func:`trajectory_netcdf` to ``path`` (through a temporary file in the
    same directory, renamed into place, so a reader never sees half a file; permissions as for
    any new file under the process's umask); returns the path.

    Raises:
        FileNotFoundError: the directory of ``path`` does not exist.
        ValueError: as :func:`trajectory_netcdf`.
    """
    items, fixes = _check(tracks, end_fix)
    target = Path(path)
    if not target.parent.is_dir():
        raise FileNotFoundError(errno.ENOENT, f"no directory to write {target.name} into", str(target.parent))
    tmp = target.parent / f".{target.name}.{secrets.token_hex(8)}.tmp"
    try:
        _create(tmp, items, fixes, metadata or TrajectoryMetadata())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target
