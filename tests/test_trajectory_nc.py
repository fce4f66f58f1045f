"""The CF-1.10 trajectory NetCDF: values read back equal the tracks', several logs as a contiguous
ragged array, IOOS compliance-checker (CF 1.10 and ACDD) and OpenDrift's trajan read it, and
``driftloc localize --out track.nc`` writes it."""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np
import pytest
import xarray as xr

import driftloc
from driftloc.cli import main
from driftloc.declination import Declination
from driftloc.hmm import Credible, Regions, Track, localize
from driftloc.log import parse_log
from driftloc.model import Model
from driftloc.trajectory_nc import (
    QC_ESTIMATED,
    QC_FIXED,
    TrajectoryMetadata,
    credible_radius_km,
    region_codes,
    region_flag_meaning,
    trajectory_netcdf,
    write_trajectory_netcdf,
)

LOG_NO_END = {
    "log_id": "dive-0017",
    "depth_m": 0,
    "start_time": "2024-10-17T02:00:00Z",
    "interval_s": 43200,
    "start": {"lat": 45.0, "lon": -124.6},
    "compass": "N N NE idle E",
}
CREATED = datetime(2025, 1, 2, 3, 4, 5, tzinfo=UTC)
#: data variables for which the CF standard-name table has no name (posterior probability,
#: credible-region size): ACDD's checker asks every data variable for one
WITHOUT_STANDARD_NAME = {"posterior", "credible_area", "credible_radius"}


@pytest.fixture(scope="module")
def tracks(wcofs_model: Model) -> tuple[tuple[Track, Track], tuple[bool, bool]]:
    """Two logs of one drifter: the first without an end fix, the second (later, longer) with one."""
    first = localize(wcofs_model.chain, parse_log(LOG_NO_END), groups=wcofs_model.groups)
    second_log = parse_log(
        {
            **LOG_NO_END,
            "log_id": "dive-0018",
            "start_time": "2024-10-19T14:00:00Z",
            "start": {"lat": float(first.lat[-1]), "lon": float(first.lon[-1])},
            "end": {"lat": float(first.lat[0]), "lon": float(first.lon[0])},
            "compass": "S SW S idle idle W S",
        }
    )
    second = localize(wcofs_model.chain, second_log, groups=wcofs_model.groups)
    return (first, second), (False, True)


def _with_regions(track: Track, log_id: str, labels: tuple[str, ...]) -> Track:
    """``track`` as another log ten days later whose points cycle through region ``labels``."""
    per_point = tuple(labels[i % len(labels)] for i in range(track.n_points))
    regions = Regions(final=per_point[-1], attractors=(), labels=per_point)
    return replace(track, log_id=log_id, times=track.times + np.timedelta64(10, "D"), regions=regions)


def _metadata(model: Model, **fields: Any) -> TrajectoryMetadata:
    return TrajectoryMetadata.from_model(model.meta, drifter_id="d-17", created=CREATED, **fields)


def _chars(var: netCDF4.Variable) -> list[str]:
    var.set_auto_chartostring(False)
    return [bytes(row).rstrip(b"\0").decode() for row in np.asarray(var[:])]


def test_round_trip_two_logs_as_contiguous_ragged_array(tmp_path: Path, tracks, wcofs_model: Model) -> None:
    (a, b), (fix_a, fix_b) = tracks
    c = _with_regions(b, "dive-0019", ("B(1,2)", "B_2", "B(1)", "B_1"))
    fixes = (fix_a, fix_b, True)
    path = write_trajectory_netcdf([a, b, c], tmp_path / "d-17.nc", end_fix=fixes, metadata=_metadata(wcofs_model))
    with netCDF4.Dataset(path) as ds:
        assert ds.featureType == "trajectory"
        assert ds.Conventions == "CF-1.10, ACDD-1.3"
        assert ds.dimensions["trajectory"].size == 3
        assert ds.dimensions["index"].size == a.n_points + b.n_points + c.n_points
        assert ds["trajectory"].cf_role == "trajectory_id"
        assert _chars(ds["trajectory"]) == ["dive-0017", "dive-0018", "dive-0019"]
        assert ds["rowSize"].sample_dimension == "index"
        counts = ds["rowSize"][:].tolist()
        assert counts == [a.n_points, b.n_points, c.n_points]
        for name, std, units in (
            ("time", "time", "seconds since 1970-01-01 00:00:00"),
            ("lat", "latitude", "degrees_north"),
            ("lon", "longitude", "degrees_east"),
            ("depth", "depth", "m"),
        ):
            assert (ds[name].standard_name, ds[name].units) == (std, units)
        for name in ("posterior", "credible_area", "credible_radius", "region", "position_qc"):
            assert ds[name].dimensions == ("index",)
            # lat/lon are not named: xarray keeps them data variables, which trajan needs
            assert ds[name].coordinates.split() == ["time", "depth", "cell"]
        labels = ds["region"].region_labels.split()
        # the sample model's tracks are in B(out) (open edges: its box drains), the third cycles
        assert labels == ["B_1", "B_2", "B(1)", "B(out)", "B(1,2)"]
        assert ds["region"].flag_values.tolist() == [0, 1, 2, 3, 4]
        assert ds["region"].flag_meanings == (
            "attractor_B_1 attractor_B_2 domain_of_B_1 domain_of_outside boundary_of_B_1_B_2"
        )
        start = 0
        for track, end_fix, n in zip((a, b, c), fixes, counts, strict=True):
            part = slice(start, start + n)
            start += n
            when = netCDF4.num2date(ds["time"][part], ds["time"].units, only_use_cftime_datetimes=False)
            assert [np.datetime64(t, "s") for t in when] == list(track.times)
            np.testing.assert_array_equal(ds["lat"][part], track.lat)
            np.testing.assert_array_equal(ds["lon"][part], track.lon)
            np.testing.assert_array_equal(ds["cell"][part], track.cells)
            np.testing.assert_array_equal(ds["posterior"][part], track.posterior)
            np.testing.assert_array_equal(ds["credible_area"][part], track.credible.area_km2)
            # the radius of the disc with the credible region's area
            np.testing.assert_allclose(math.pi * ds["credible_radius"][part] ** 2, track.credible.area_km2, rtol=1e-12)
            assert [labels[int(c)] for c in ds["region"][part]] == list(track.regions.labels)
            qc = ds["position_qc"][part].tolist()
            assert qc[0] == QC_FIXED and set(qc[1:-1]) == {QC_ESTIMATED}
            assert qc[-1] == (QC_FIXED if end_fix else QC_ESTIMATED)
            np.testing.assert_array_equal(ds["depth"][part], np.zeros(n))
        assert ds["position_qc"].flag_meanings == "fixed estimated"
        assert ds["position_qc"].flag_values.tolist() == [QC_FIXED, QC_ESTIMATED]
        assert ds["credible_radius"].credible_level == a.credible.level
        # provenance
        meta = wcofs_model.meta
        assert (ds.model_id, ds.model_name, ds.roms_source) == (meta.model_id, meta.name, meta.source)
        assert ds.driftloc_version == driftloc.__version__
        assert ds.magnetic_declination_applied == "none"
        assert "magnetic_declination_deg" not in ds.ncattrs()
        assert ds.drifter_id == "d-17"
        assert ds.date_created == "2025-01-02T03:04:05Z"
        lat = np.concatenate([a.lat, b.lat])
        lon = np.concatenate([a.lon, b.lon])
        assert (ds.geospatial_lat_min, ds.geospatial_lat_max) == (lat.min(), lat.max())
        assert (ds.geospatial_lon_min, ds.geospatial_lon_max) == (lon.min(), lon.max())
        assert ds.time_coverage_start == "2024-10-17T02:00:00Z"
        assert ds.time_coverage_end == str(c.times[-1]) + "Z"
        assert ds.time_coverage_resolution == "PT43200S"


def test_bytes_in_memory_hold_the_same_file(tracks, wcofs_model: Model, tmp_path: Path) -> None:
    (a, b), fixes = tracks
    meta = _metadata(wcofs_model, declination_deg=14.96)
    data = trajectory_netcdf([a, b], end_fix=fixes, metadata=meta)
    assert data[:4] == b"CDF\x02"  # netCDF classic, 64-bit offsets
    path = write_trajectory_netcdf([a, b], tmp_path / "t.nc", end_fix=fixes, metadata=meta)
    # compact (no padding; a header of a few kB, then 55 bytes a point) and readable as any new file
    assert len(data) == path.stat().st_size < 8_000 + 55 * (a.n_points + b.n_points)
    umask = os.umask(0o022)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    assert [p.name for p in tmp_path.iterdir()] == ["t.nc"]  # no temporary file left
    with netCDF4.Dataset("in-memory", memory=data) as mem, netCDF4.Dataset(path) as disk:
        assert mem.ncattrs() == disk.ncattrs()
        assert {k: str(mem.getncattr(k)) for k in mem.ncattrs()} == {k: str(disk.getncattr(k)) for k in disk.ncattrs()}
        assert mem.magnetic_declination_deg == 14.96
        for name in disk.variables:
            np.testing.assert_array_equal(mem[name][:], disk[name][:])


def test_xarray_decodes_times_positions_and_region_flags(tracks, wcofs_model: Model, tmp_path: Path) -> None:
    (a, b), fixes = tracks
    path = write_trajectory_netcdf([a, b], tmp_path / "t.nc", end_fix=fixes, metadata=_metadata(wcofs_model))
    with xr.open_dataset(path) as ds:
        assert ds["trajectory"].values.tolist() == ["dive-0017", "dive-0018"]
        assert {"time", "depth", "cell"} <= set(ds.coords)
        assert {"lat", "lon"} <= set(ds.data_vars)
        np.testing.assert_array_equal(ds["time"].values, np.concatenate([a.times, b.times]).astype("datetime64[ns]"))
        meanings = ds["region"].attrs["flag_meanings"].split()
        words = [meanings[int(c)] for c in ds["region"].values[: a.n_points]]
        assert words == [region_flag_meaning(r) for r in a.regions.labels]


def _failed(section: dict[str, Any], priority: str) -> list[tuple[str, list[str]]]:
    return [(r["name"], r["msgs"]) for r in section[priority] if r["value"][0] < r["value"][1]]


def _check_compliance(path: Path, tmp_path: Path) -> dict[str, Any]:
    runner = pytest.importorskip(
        "compliance_checker.runner", reason="IOOS compliance-checker not installed (dev extra)"
    )
    runner.CheckSuite.load_all_available_checkers()
    out = tmp_path / f"{path.stem}-report.json"
    runner.ComplianceChecker.run_checker(
        str(path), ["cf:1.10", "acdd"], 0, "normal", output_filename=str(out), output_format="json_new"
    )
    return json.loads(out.read_text())[str(path)]


VARIANTS = ["two logs with regions and depth", "one log without regions or depth"]


@pytest.fixture(scope="module")
def compliance_reports(tracks, wcofs_model: Model, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """compliance-checker's CF 1.10 and ACDD report of each of :data:`VARIANTS`, run once."""
    tmp = tmp_path_factory.mktemp("compliance")
    (a, b), fixes = tracks
    b = _with_regions(b, b.log_id, ("B(1,2)", "B_2", "B(1)", "B_1"))
    two = write_trajectory_netcdf([a, b], tmp / "two.nc", end_fix=fixes, metadata=_metadata(wcofs_model))
    bare = replace(a, regions=None)
    one = write_trajectory_netcdf(bare, tmp / "one.nc", end_fix=False, metadata=TrajectoryMetadata())
    with netCDF4.Dataset(one) as ds:
        assert "region" not in ds.variables and "depth" not in ds.variables
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "The ioos_sos checker is deprecated", DeprecationWarning)
        warnings.filterwarnings("ignore", "Passing the dataset to every single check", DeprecationWarning)
        return {VARIANTS[0]: _check_compliance(two, tmp), VARIANTS[1]: _check_compliance(one, tmp)}


@pytest.mark.parametrize("variant", VARIANTS)
def test_compliance_checker_cf_and_acdd(variant: str, compliance_reports: dict[str, Any]) -> None:
    report = compliance_reports[variant]
    cf = report["cf:1.10"]
    assert cf["high_count"] == 0, _failed(cf, "high_priorities")
    assert cf["medium_count"] == 0, _failed(cf, "medium_priorities")
    acdd = report["acdd"]
    # the only highly-recommended ACDD attribute missing is a standard_name where CF has none:
    # any other high-priority finding fails here
    failed = _failed(acdd, "high_priorities")
    assert acdd["high_count"] == len(failed) == len(WITHOUT_STANDARD_NAME), failed
    assert {name.split('"')[1] for name, _ in failed} == WITHOUT_STANDARD_NAME
    assert all(msgs == ["standard_name"] for _, msgs in failed)
    # every recommended attribute driftloc can know is there (ACDD's medium-priority list)
    medium = dict(_failed(acdd, "medium_priorities"))
    missing = {m.removesuffix(" not present") for m in medium.pop("Global Attributes", [])}
    assert medium == {}
    assert missing <= {
        "acknowledgment/acknowledgement",
        "naming_authority",
        "creator_url",
        "creator_email",
        "institution",
        "project",
        "license",
        "publisher_name",
        "publisher_url",
        "publisher_email",
        "geospatial_vertical_min",
        "geospatial_vertical_max",
        "geospatial_vertical_positive",
        "geospatial_bounds_vertical_crs",
    }, missing


@pytest.mark.xfail(
    strict=True,
    reason="issue 18's target, not met: ACDD asks every data variable for a standard_name and CF's "
    "table (v93) has none for a posterior probability or a credible-region size; an invented name "
    "fails CF 3.3 (high), and ancillary_variables on lat/lon does not exempt them (compliance-checker "
    "6.1; see docs/trajectory-netcdf.md). Strict: once nothing fails, this XPASS fails the run.",
)
@pytest.mark.parametrize("variant", VARIANTS)
def test_no_high_priority_failure_in_cf_or_acdd(variant: str, compliance_reports: dict[str, Any]) -> None:
    report = compliance_reports[variant]
    failures = _failed(report["cf:1.10"], "high_priorities") + _failed(report["acdd"], "high_priorities")
    assert failures == []


def test_trajan_reads_two_trajectories(tracks, wcofs_model: Model, tmp_path: Path) -> None:
    pytest.importorskip("trajan", reason="OpenDrift's trajan not installed (dev extra)")
    (a, b), fixes = tracks
    path = write_trajectory_netcdf([a, b], tmp_path / "t.nc", end_fix=fixes, metadata=_metadata(wcofs_model))
    # trajan 0.12 converts a contiguous ragged array from its data variables only: the file keeps
    # lat/lon out of the coordinates attribute, so it opens as written
    with xr.open_dataset(path) as opened:
        tj = opened.traj
        assert tj.is_ragged()
        assert tj.ds.sizes["trajectory"] == 2
        assert tj.ds["trajectory"].values.tolist() == ["dive-0017", "dive-0018"]
        for k, track in enumerate((a, b)):
            n = track.n_points
            np.testing.assert_array_equal(tj.ds["lon"].values[k, :n], track.lon)
            np.testing.assert_array_equal(tj.ds["lat"].values[k, :n], track.lat)
            np.testing.assert_array_equal(tj.ds["time"].values[k, :n], track.times.astype("datetime64[ns]"))
            np.testing.assert_array_equal(tj.ds["posterior"].values[k, :n], track.posterior)
            assert np.all(np.isnan(tj.ds["lon"].values[k, n:]))
        # trajan's own geodesy (WGS 84) against great circles on a sphere of radius 6371 km
        np.testing.assert_allclose(tj.length().values, [_length_m(a), _length_m(b)], rtol=5e-3)
        assert tj.timestep() == np.timedelta64(43200, "s")


def _length_m(track: Track) -> float:
    """Great-circle length of a track on a sphere of radius 6371 km (haversine), m."""
    lat, lon = np.radians(track.lat), np.radians(track.lon)
    h = np.sin(np.diff(lat) / 2) ** 2 + np.cos(lat[:-1]) * np.cos(lat[1:]) * np.sin(np.diff(lon) / 2) ** 2
    return float(np.sum(2 * 6371e3 * np.arcsin(np.sqrt(h))))


def test_region_flag_meanings_are_cf_words_in_attractor_order() -> None:
    assert region_flag_meaning("B_1") == "attractor_B_1"
    assert region_flag_meaning("B(2)") == "domain_of_B_2"
    assert region_flag_meaning("B(1,3)") == "boundary_of_B_1_B_3"
    assert region_flag_meaning("odd (label)") == "odd_label"
    t = Track(
        log_id="x",
        times=np.array(["2024-01-01T00", "2024-01-01T01", "2024-01-01T02", "2024-01-01T03"], dtype="datetime64[s]"),
        cells=np.arange(4),
        lon=np.zeros(4),
        lat=np.zeros(4),
        posterior=np.ones(4),
        log_probability=0.0,
        log_likelihood=0.0,
        credible=Credible(level=0.9, area_km2=np.ones(4), n_cells=np.ones(4, dtype=np.int64)),
        regions=Regions(final="B_2", attractors=(), labels=("B(1,2)", "B_10", "B(1)", "B_2")),
    )
    labels, codes = region_codes([t])
    assert labels == ("B_2", "B_10", "B(1)", "B(1,2)")
    assert codes[0].tolist() == [3, 1, 2, 0]
    np.testing.assert_allclose(credible_radius_km(np.array([math.pi, 4 * math.pi])), [1.0, 2.0])


def test_bad_input_is_named(tracks) -> None:
    (a, b), _ = tracks
    with pytest.raises(ValueError, match="no track"):
        trajectory_netcdf([], end_fix=False)
    with pytest.raises(ValueError, match="appears twice"):
        trajectory_netcdf([a, a], end_fix=False)
    with pytest.raises(ValueError, match="end_fix has 1 entries for 2 tracks"):
        trajectory_netcdf([a, b], end_fix=[True])
    with pytest.raises(ValueError, match="different credible levels"):
        trajectory_netcdf([a, replace(b, credible=replace(b.credible, level=0.5))], end_fix=False)
    with pytest.raises(ValueError, match="strictly increasing"):
        trajectory_netcdf(replace(a, times=a.times[::-1].copy()), end_fix=False)


def test_each_tracks_warnings_and_declination_are_global_attributes(tracks, tmp_path: Path) -> None:
    (a, b), fixes = tracks
    warned = replace(a, warnings=("the end fix is 12.3 km from anything reachable", "start moved to water"))
    turned = replace(b, warnings=(), declination=Declination(deg=15.25, model="WMM-2025"))
    path = write_trajectory_netcdf([warned, turned], tmp_path / "t.nc", end_fix=fixes)
    with netCDF4.Dataset(path) as ds:
        assert ds.track_warnings.split("\n") == [
            "dive-0017: the end fix is 12.3 km from anything reachable",
            "dive-0017: start moved to water",
        ]
        assert ds.magnetic_declination_per_track.split("\n") == [
            "dive-0017: none (true north)",
            "dive-0018: 15.25 degrees east (WMM-2025)",
        ]
        assert ds.magnetic_model == "WMM-2025"
    plain = [replace(t, warnings=(), declination=None) for t in (a, b)]
    with netCDF4.Dataset("m", memory=trajectory_netcdf(plain, end_fix=fixes)) as ds:
        assert ds.track_warnings == "none" and "magnetic_model" not in ds.ncattrs()


def test_cli_localize_chooses_netcdf_by_suffix(tmp_path: Path, wcofs_model: Model, capsys) -> None:
    log = tmp_path / "log.json"
    log.write_text(json.dumps({**LOG_NO_END, "end": {"lat": 45.05, "lon": -124.6}}))
    args = ["localize", "--model", str(wcofs_model.path), "--log", str(log), "--out"]
    assert main([*args, str(tmp_path / "track.NC")]) == 0
    with netCDF4.Dataset(tmp_path / "track.NC") as ds:
        assert ds.featureType == "trajectory" and ds.model_id == wcofs_model.meta.model_id
        assert _chars(ds["trajectory"]) == ["dive-0017"]
        qc = ds["position_qc"][:].tolist()
        assert qc[0] == qc[-1] == QC_FIXED  # the log has an end fix
        cells = ds["cell"][:].tolist()
        # the 2-day log runs past the frozen sample model's day: the track's warning is in the file
        assert ds.track_warnings.startswith("dive-0017: log 'dive-0017' runs until")
        assert ds.magnetic_declination_per_track == "dive-0017: none (true north)"
        assert ds.magnetic_declination_applied == "none"
    log.write_text(json.dumps({**LOG_NO_END, "north": "magnetic"}))
    assert main([*args, str(tmp_path / "magnetic.nc")]) == 0
    with netCDF4.Dataset(tmp_path / "magnetic.nc") as ds:
        assert 10 < ds.magnetic_declination_deg < 20  # east on the Oregon shelf
        assert ds.magnetic_model.startswith("WMM")
        assert ds.magnetic_declination_per_track == (
            f"dive-0017: {ds.magnetic_declination_deg:g} degrees east ({ds.magnetic_model})"
        )
    log.write_text(json.dumps({**LOG_NO_END, "end": {"lat": 45.05, "lon": -124.6}}))
    for name in ("track.geojson", "track.json", "track.txt"):
        assert main([*args, str(tmp_path / name)]) == 0
        feature = json.loads((tmp_path / name).read_text())
        assert feature["type"] == "Feature" and feature["properties"]["cells"] == cells
    assert "CF-1.10 trajectory NetCDF" in capsys.readouterr().err
    assert main([*args, str(tmp_path / "missing" / "track.nc")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    # warnings first (the 2-day log runs past the frozen sample model's day), then the error
    assert any(line.startswith("warning: log 'dive-0017' runs until") for line in err[:-1])
    assert (
        err[-1] == f"driftloc localize: error: [Errno 2] no directory to write track.nc into: '{tmp_path / 'missing'}'"
    )
