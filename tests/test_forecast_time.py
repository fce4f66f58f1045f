"""Forecast time: steps of dt through the records, refusal of series that cannot serve dt, the
schedule by time, validity of a log against the time a chain covers, old models."""

from __future__ import annotations

import json
from dataclasses import replace
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
import xarray as xr

from driftloc import timeline
from driftloc.cellmap import build_chain, grid_from_layer
from driftloc.errors import LogError, RomsError
from driftloc.fields import regular_layer
from driftloc.flow import GridField, advect
from driftloc.hmm import LocalizeOptions, localize
from driftloc.log import CompassLog
from driftloc.model import load_model, make_model, save_model, sha256_file

T0 = np.datetime64("2024-01-01T00:00:00", "s")
HOUR = 3600.0
DAY = 86400.0

IGNORE_END = LocalizeOptions(end="ignore")


def east_then_west(hours: int = 48, cells_per_12h: float = 2.0, ny: int = 7, nx: int = 61):
    """Hourly records of a uniform current: east for the first day, west afterwards (0 at 24 h)."""
    speed = cells_per_12h * 1000.0 / 43200.0
    t = np.arange(hours + 1, dtype=np.float64)
    sign = np.sign(24.0 - t)
    u = sign[:, None, None] * speed * np.ones((hours + 1, ny, nx))
    times = T0 + (t * HOUR).astype("timedelta64[s]")
    return regular_layer(u, np.zeros_like(u), 1000.0, times=times, name="east-then-west")


def _log(chain, compass: str, start_time: datetime, cell: tuple[int, int] = (3, 30)) -> CompassLog:
    c = int(chain.grid.id_map[cell])
    return CompassLog(
        log_id="tv",
        depth_m=0.0,
        start_time=start_time,
        interval_s=chain.dt,
        start={"lon": float(chain.grid.lon[c]), "lat": float(chain.grid.lat[c])},
        compass=compass,
    )


@pytest.fixture(scope="module")
def ew_chain():
    return build_chain(east_then_west(), dt=43200.0, r=0.8, time_varying=True, littoral=0)


def test_time_varying_model_prefers_the_log_that_follows_the_flow_in_time(ew_chain):
    # 12 h steps over 48 hourly records: 4 steps, the first two east, the last two west
    assert len(ew_chain.P) == 4
    np.testing.assert_array_equal(ew_chain.times, T0 + np.arange(4) * np.timedelta64(43200, "s"))
    start = datetime(2024, 1, 1, tzinfo=UTC)
    ll = {c: localize(ew_chain, _log(ew_chain, c, start), IGNORE_END).log_likelihood for c in ("E E W W", "E E E E")}
    assert ll["E E W W"] > ll["E E E E"] + 5.0
    # a log starting at noon uses the second step first: one more step east, then west
    noon = start + timedelta(hours=12)
    ll = {c: localize(ew_chain, _log(ew_chain, c, noon), IGNORE_END).log_likelihood for c in ("E W W", "E E E")}
    assert ll["E W W"] > ll["E E E"] + 5.0


def test_a_step_averages_the_tide_of_its_records():
    # a 12 h tide of 0.5 m/s on a 0.05 m/s mean, hourly snapshots: one 12 h step carries the water
    # by the mean (2.16 km = 2 cells), the snapshot at high tide frozen for 12 h by 24 cells
    t = np.arange(25, dtype=np.float64)
    u = (0.05 + 0.5 * np.cos(2 * np.pi * t / 12.0))[:, None, None] * np.ones((25, 5, 41))
    layer = regular_layer(u, np.zeros_like(u), 1000.0, times=T0 + (t * HOUR).astype("timedelta64[s]"))
    tv = build_chain(layer, dt=43200.0, r=1.0, rule="image", time_varying=True, littoral=0, edges="closed")
    frozen = build_chain(layer, dt=43200.0, r=1.0, rule="image", littoral=0, edges="closed")
    c = int(tv.grid.id_map[2, 5])
    assert len(tv.P) == 2
    assert tv.grid.ix[tv.P[0][c].indices[0]] == 5 + 2
    assert frozen.grid.ix[frozen.P[0][c].indices[0]] == min(5 + 24, 40)
    np.testing.assert_allclose(tv.u[0], 0.05, atol=1e-12)  # the step's time mean


def test_advection_interpolates_the_records_in_time():
    # u ramps linearly from 0 to 0.2 m/s over 10 hourly records: x(t) = 0.01 t^2 / 3600 ... exactly
    # what RK4 gives on the linear interpolant; both engines agree
    t = np.arange(11, dtype=np.float64)
    u = (0.02 * t)[:, None, None] * np.ones((11, 5, 200))
    layer = regular_layer(u, np.zeros_like(u), 100.0, times=T0 + (t * HOUR).astype("timedelta64[s]"))
    grid = grid_from_layer(layer, littoral=0)
    field = GridField.from_layer(layer, grid)
    assert field.times is not None
    for engine in ("numba", "numpy"):
        e, x = advect(field, [2.0], [10.0], steps=2, dt=3 * HOUR, substep_s=1800.0, engine=engine, start_record=1)
        # from 1 h: u(s) = 0.02 (1 + s/3600) m/s -> displacement 0.02 (s + s^2 / 7200) m, in 100 m cells
        for k, s in enumerate((0.0, 3 * HOUR, 6 * HOUR)):
            assert x[k, 0] == pytest.approx(10.0 + 0.02 * (s + s * s / 7200.0) / 100.0, rel=1e-9)
        assert e[-1, 0] == pytest.approx(2.0)


def test_builds_that_cannot_serve_dt_are_refused(wcofs_path, tmp_path):
    from driftloc.build import build_model

    # the shipped sample holds 4 hourly records: 3 h, less than one 12 h step
    with pytest.raises(RomsError, match=r"WCOFS_subset\.nc.*span 3 h, less than one step of dt = 43200 s"):
        build_model(wcofs_path, out=tmp_path / "m", time_varying=True, dt=43200.0)
    assert not (tmp_path / "m").exists()
    # a gap: records at 1, 2, 3, 8, 9 h cannot serve 3 h steps
    with xr.open_dataset(wcofs_path, decode_times=False) as ds:
        ds = ds.load()
    series = xr.concat(
        [ds, ds.assign_coords(ocean_time=ds.ocean_time + 7 * 3600)],
        dim="ocean_time",
        data_vars="minimal",
        coords="minimal",
        compat="override",
    )
    series = series.isel(ocean_time=[0, 1, 2, 4, 5])  # 1, 2, 3, 8, 9 h
    gappy = tmp_path / "gappy.nc"
    series.to_netcdf(gappy)
    with pytest.raises(RomsError, match=r"gappy\.nc.*are 5 h apart, more than one step of dt = 10800 s"):
        build_model(gappy, out=tmp_path / "g", time_varying=True, dt=10800.0)
    # records without a time, and steps that are no whole number of seconds
    layer = east_then_west(hours=4)
    with pytest.raises(RomsError, match="needs record times"):
        timeline.step_starts(np.array(["NaT"] * 3, dtype="datetime64[s]"), 3600.0, "x.nc")
    with pytest.raises(RomsError, match="whole number of seconds"):
        build_chain(layer, dt=1800.5, time_varying=True)


def test_schedule_serves_each_step_by_time():
    steps = T0 + np.arange(4) * np.timedelta64(43200, "s")
    np.testing.assert_array_equal(timeline.schedule(steps, 43200.0, 6, first=1), [1, 2, 3, 3, 3, 3])
    # nearest step start, ties to the earlier one
    when = T0 + np.array([0, 21599, 21600, 21601, 200000], dtype="timedelta64[s]")
    np.testing.assert_array_equal(timeline.nearest_step(steps, when), [0, 0, 0, 1, 3])
    # models written before forecast time: one matrix per hourly record, served by time all the same
    hourly = T0 + np.arange(30) * np.timedelta64(3600, "s")
    np.testing.assert_array_equal(timeline.schedule(hourly, 43200.0, 4, first=2), [2, 14, 26, 29])
    # no times: the next matrix each step
    nat = np.array(["NaT"] * 3, dtype="datetime64[s]")
    np.testing.assert_array_equal(timeline.schedule(nat, 43200.0, 4), [0, 1, 2, 2])


def test_validity_holds_or_refuses_past_the_window():
    covers = (T0, T0 + np.timedelta64(2 * 86400, "s"))  # two days
    start = datetime(2024, 1, 1, tzinfo=UTC)
    inside = timeline.check_validity(covers, start, 4, 43200.0)
    assert (
        inside.inside and inside.warning is None and inside.covers == ("2024-01-01T00:00:00Z", "2024-01-03T00:00:00Z")
    )
    late = timeline.check_validity(covers, start, 6, 43200.0)
    assert late.held_from == "2024-01-03T00:00:00Z" and late.held_until is None
    assert "past the model's end 2024-01-03T00:00:00Z" in late.warning and "held from 2024-01-03" in late.warning
    with pytest.raises(LogError, match="runs until 2024-01-04T00:00:00Z, past the model's end"):
        timeline.check_validity(covers, start, 6, 43200.0, policy="refuse")
    early = timeline.check_validity(covers, start - timedelta(days=1), 2, 43200.0)
    assert early.held_until == "2024-01-01T00:00:00Z" and early.held_from is None
    # a step at least half inside is inside: 6 h late on a 12 h step
    assert timeline.check_validity(covers, start + timedelta(hours=6), 4, 43200.0).inside
    assert not timeline.check_validity(covers, start + timedelta(hours=7), 4, 43200.0).inside
    assert timeline.check_validity(None, start, 4, 43200.0).covers is None
    with pytest.raises(LogError, match="unknown validity policy"):
        timeline.check_validity(covers, start, 4, 43200.0, policy="ignore")


def test_a_chain_covers_its_steps_or_its_frozen_validity(ew_chain):
    assert ew_chain.covers == (T0, T0 + np.timedelta64(2 * 86400, "s"))
    frozen = build_chain(east_then_west(hours=2), dt=43200.0, littoral=0, validity_s=3 * DAY)
    assert frozen.covers == (T0, T0 + np.timedelta64(3 * 86400, "s"))
    assert ew_chain.matrix_at(datetime(2024, 1, 1, 13, tzinfo=UTC)) == 1


def test_model_keeps_forecast_time_and_old_models_load(ew_chain, tmp_path):
    model = save_model(make_model(ew_chain, name="ew"), tmp_path / "ew")
    meta = model.meta
    assert meta.time_axis == "steps" and meta.edges == "open" and meta.time_varying
    assert (meta.valid_from, meta.valid_to) == ("2024-01-01T00:00:00Z", "2024-01-03T00:00:00Z")
    assert meta.record_times == tuple(f"2024-01-0{1 + h // 24}T{h % 24:02d}:00:00Z" for h in (0, 12, 24, 36))
    loaded = load_model(model.path)
    assert loaded.chain.covers == ew_chain.covers and loaded.chain.edges == "open"
    for k in range(4):
        np.testing.assert_array_equal(loaded.chain.exit_probability(k), ew_chain.exit_probability(k))
    # a model written before forecast time and open edges: no exit, no new metadata
    old = tmp_path / "old"
    frozen = build_chain(east_then_west(hours=2), dt=43200.0, littoral=0, edges="closed")
    save_model(make_model(frozen, name="old"), old)
    doc = json.loads((old / "model.json").read_text())
    for key in ("time_axis", "edges", "source_records"):
        del doc["meta"][key]
    doc["meta"]["valid_to"] = "2024-01-02T00:00:00Z"
    with xr.open_dataset(old / "cells.nc") as ds:
        cells = ds.load().drop_vars("exit")
    cells.to_netcdf(old / "cells.nc")  # written again: as the old writer did (no exit variable)
    doc["files"]["cells.nc"] = sha256_file(old / "cells.nc")
    (old / "model.json").write_text(json.dumps(doc))
    legacy = load_model(old)
    assert legacy.meta.time_axis == "records" and legacy.chain.edges == "closed" and not legacy.chain.leaks
    assert legacy.chain.covers == (T0, T0 + np.timedelta64(86400, "s"))
    np.testing.assert_array_equal(legacy.chain.exit_probability(0), 0.0)


def test_localize_holds_or_refuses_a_log_past_the_model_and_checks_its_depth(ew_chain):
    start = datetime(2024, 1, 1, tzinfo=UTC)
    inside = localize(ew_chain, _log(ew_chain, "E E W W", start), IGNORE_END)
    assert inside.validity is not None and inside.validity.inside
    # six 12 h steps on a model that covers two days: the last matrix is held, and the track says so
    late = localize(ew_chain, _log(ew_chain, "E E W W W W", start), IGNORE_END)
    assert late.validity is not None and late.validity.held_from == "2024-01-03T00:00:00Z"
    props = late.to_geojson()["properties"]["validity"]
    assert props["held_from"] == "2024-01-03T00:00:00Z" and "past the model's end" in props["warning"]
    with pytest.raises(LogError, match=r"log 'tv' runs until 2024-01-04T00:00:00Z, past the model's end"):
        localize(ew_chain, _log(ew_chain, "E E W W W W", start), replace(IGNORE_END, validity="refuse"))
    deep = _log(ew_chain, "E E W W", start).model_copy(update={"depth_m": 10.0})
    with pytest.raises(LogError, match="drifted at 10 m but the model is of the 0 m layer"):
        localize(ew_chain, deep)
