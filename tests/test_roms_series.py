"""Forecast series (each time from the newest cycle), time means, and what a frozen model says
about its record; through the library and through ``driftloc build``."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st

from driftloc.cli import main
from driftloc.errors import RomsError
from driftloc.model import load_model
from driftloc.roms import plan_series, read_layer, time_mean, window_weights
from tests.romsfactory import LAYOUTS, forecast_cycles, sample_dataset, with_reference_time
from tests.support.hypothesis_profiles import examples

HOUR = np.timedelta64(3600, "s")
T0 = np.datetime64("2024-10-17T00:00:00", "s")


@pytest.fixture(scope="module")
def sample_ds() -> xr.Dataset:
    return sample_dataset()


def _write(ds: xr.Dataset, path) -> str:
    ds.drop_encoding().to_netcdf(path)
    return str(path)


# ----------------------------------------------------------------------------- planning a series


@st.composite
def _series(draw):
    n_files = draw(st.integers(1, 5))
    times = [
        T0 + HOUR * np.array(draw(st.lists(st.integers(0, 12), min_size=1, max_size=8)), dtype=np.int64)
        for _ in range(n_files)
    ]
    cycles = [T0 + HOUR * draw(st.integers(-3, 12)) for _ in range(n_files)]
    return times, cycles


@settings(max_examples=examples(200), deadline=None)
@given(_series())
def test_plan_takes_each_time_once_from_the_newest_cycle(series):
    times, cycles = series
    plan = plan_series([f"f{i}.nc" for i in range(len(times))], times, cycles)
    # brute force: every (file, record) holding a time competes; the newest cycle wins, then the
    # file given later, then the record written later
    best: dict[np.datetime64, tuple[np.datetime64, int, int]] = {}
    for f, ts in enumerate(times):
        for k, t in enumerate(ts):
            key = (cycles[f], f, k)
            if t not in best or key > best[t]:
                best[t] = key
    expected = sorted(best)
    np.testing.assert_array_equal(plan.times, np.array(expected, dtype="datetime64[s]"))
    assert [(int(f), int(k)) for f, k in zip(plan.file_index, plan.record, strict=True)] == [
        best[t][1:] for t in expected
    ]
    assert plan.replaced + plan.repeated == sum(len(t) for t in times) - len(expected)


def test_newest_cycle_wins_whatever_order_the_files_come_in(tmp_path, sample_ds, wcofs_layer):
    older, newer = forecast_cycles(sample_ds)
    a = _write(older, tmp_path / "cycle-a.nc")
    b = _write(newer, tmp_path / "cycle-b.nc")
    for files in ([a, b], [b, a]):
        layer = read_layer(files)
        np.testing.assert_array_equal(layer.times, wcofs_layer.times)
        np.testing.assert_allclose(layer.u, wcofs_layer.u, atol=1e-12, equal_nan=True)
        assert "2 repeated time(s) taken from newer cycles" in layer.attrs["series"]
    # one time from the series, interpolated across the two files
    mid = read_layer([a, b], time="2024-10-17T01:30:00Z", time_method="linear")
    np.testing.assert_allclose(mid.u[0], 0.5 * (wcofs_layer.u[0] + wcofs_layer.u[1]), atol=1e-12, equal_nan=True)


def test_reference_time_decides_the_cycle_before_the_first_record(tmp_path, sample_ds, wcofs_layer):
    """A file whose records start earlier but whose cycle is later (its forecast_reference_time)
    is the newer one."""
    older, newer = forecast_cycles(sample_ds)  # the overlap 02-03 h of ``older`` is stale
    fresh = with_reference_time(newer.isel(ocean_time=[0, 1]), "2024-10-17T03:00:00")  # 02, 03 h
    stale = with_reference_time(older.isel(ocean_time=[1, 2]), "2024-10-17T00:00:00")  # 02, 03 h
    # the same first time: by position the stale file, given last, would win
    layer = read_layer([_write(fresh, tmp_path / "x1.nc"), _write(stale, tmp_path / "x2.nc")])
    np.testing.assert_allclose(layer.u, wcofs_layer.u[1:3], atol=1e-12, equal_nan=True)


def test_noaa_ofs_file_names_give_the_cycle(tmp_path, sample_ds, wcofs_layer):
    older, newer = forecast_cycles(sample_ds)
    stale = _write(older.isel(ocean_time=[1, 2]), tmp_path / "wcofs.t03z.20241017.fields.f001.nc")
    fresh = _write(newer.isel(ocean_time=[0, 1]), tmp_path / "wcofs.t09z.20241017.fields.f001.nc")
    # same first time: without the names' cycles the later argument (stale) would win
    layer = read_layer([fresh, stale])
    np.testing.assert_allclose(layer.u, wcofs_layer.u[1:3], atol=1e-12, equal_nan=True)


def test_series_errors_name_the_file(tmp_path, sample_ds):
    first = _write(sample_ds.isel(ocean_time=[0, 1]), tmp_path / "one.nc")
    other = _write(sample_ds.isel(ocean_time=[2, 3], xi_rho=slice(0, 36)), tmp_path / "other.nc")
    with pytest.raises(RomsError, match="a series must share one grid") as err:
        read_layer([first, other])
    assert str(err.value).startswith(other)
    timeless = _write(sample_ds.isel(ocean_time=0), tmp_path / "timeless.nc")
    with pytest.raises(RomsError, match="need record times") as err:
        read_layer([first, timeless])
    assert str(err.value).startswith(timeless)


# --------------------------------------------------------------------------------- time means


@st.composite
def _window(draw):
    steps = draw(st.lists(st.floats(60.0, 7200.0), min_size=1, max_size=10))
    times = np.concatenate([[0.0], np.cumsum(steps)])
    a = draw(st.floats(0.0, 1.0)) * times[-1]
    b = a + draw(st.floats(0.01, 1.0)) * (times[-1] - a)
    values = np.array(draw(st.lists(st.floats(-2, 2), min_size=len(times), max_size=len(times))))
    return times, a, b, values


@settings(max_examples=examples(300), deadline=None)
@given(_window())
def test_window_weights_integrate_the_linear_interpolant(case):
    times, a, b, values = case
    if b - a < 1e-6:
        return
    w = window_weights(times, a, b)
    # reference: the trapezoid rule through every breakpoint is exact for a piecewise-linear field
    xs = np.unique(np.concatenate([[a, b], times[(times > a) & (times < b)]]))
    reference = np.trapezoid(np.interp(xs, times, values), xs)
    assert w @ values == pytest.approx(reference, abs=1e-9 * max(1.0, b - a))
    assert w.sum() == pytest.approx(b - a, rel=1e-12)
    assert (w >= -1e-12).all()


def test_25_hour_mean_removes_the_semidiurnal_tide(wcofs_layer):
    """Hourly snapshots of a residual current plus an M2 tide (12.42 h): one snapshot is off by
    up to the tide's amplitude, the 25 h mean is within 1 % of it of the residual."""
    times = T0 + HOUR * np.arange(40)
    hours = np.arange(40, dtype=np.float64)
    residual, amplitude = 0.05, 0.4
    tide = amplitude * np.cos(2 * np.pi * (hours + 2.0) / 12.42)
    water = ~wcofs_layer.land
    u = np.where(water, 1.0, np.nan)[None] * (residual + tide)[:, None, None]
    layer = replace(wcofs_layer, u=u, v=np.zeros_like(u), times=times)
    mean = time_mean(layer, T0 + 3 * HOUR, 25.0)
    assert mean.n_records == 1 and mean.times[0] == T0 + 3 * HOUR
    assert np.nanmax(np.abs(mean.u[0] - residual)) < 0.01 * amplitude
    assert np.nanmax(np.abs(layer.u[3] - residual)) > 0.5 * amplitude
    assert mean.attrs["time_mean_records"] == "26"
    assert mean.attrs["time_mean_end"] == "2024-10-18T04:00:00Z"
    assert np.isnan(mean.u[0][~water]).all()


def test_time_mean_needs_records_over_the_whole_window(wcofs_layer):
    with pytest.raises(RomsError, match="records cover 2024-10-17T01:00:00 .. 2024-10-17T04:00:00") as err:
        time_mean(wcofs_layer, None, 25.0)
    assert wcofs_layer.source in str(err.value)
    with pytest.raises(RomsError, match="positive number of hours"):
        time_mean(wcofs_layer, None, 0.0)


# -------------------------------------------------------------------------- driftloc build


def _meta(model_dir) -> dict:
    return json.loads((model_dir / "model.json").read_text())["meta"]


def test_build_records_which_record_a_frozen_model_holds(tmp_path, wcofs_path, capsys):
    out = tmp_path / "m"
    assert main(["build", "--roms", str(wcofs_path), "--out", str(out), "--time", "2024-10-17T02:10Z"]) == 0
    meta = _meta(out)
    assert meta["frozen_time"] == "2024-10-17T02:00:00Z"  # the nearest record, not the asked time
    assert meta["time_sampling"] == "snapshot" and meta["time_mean_window"] is None
    assert meta["source"] == "WCOFS_subset.nc"
    mean_dir = tmp_path / "mean"
    assert main(["build", "--roms", str(wcofs_path), "--out", str(mean_dir), "--time-mean", "2", "--json"]) == 0
    meta = _meta(mean_dir)
    assert meta["frozen_time"] == "2024-10-17T01:00:00Z"
    assert meta["time_mean_window"] == ["2024-10-17T01:00:00Z", "2024-10-17T03:00:00Z"]
    model = load_model(mean_dir)
    layer = read_layer(wcofs_path)
    idx = model.chain.grid.index
    expected = (0.5 * layer.u[0] + layer.u[1] + 0.5 * layer.u[2]).reshape(-1)[idx] / 2.0  # trapezoid, 3 records
    np.testing.assert_allclose(model.chain.u[0], expected, atol=1e-12)
    capsys.readouterr()
    assert main(["build", "--roms", str(wcofs_path), "--out", str(tmp_path / "x"), "--time-mean", "25"]) == 2
    assert "needs records until" in capsys.readouterr().err
    assert (
        main(["build", "--roms", str(wcofs_path), "--out", str(tmp_path / "x"), "--time-mean", "2", "--time-varying"])
        == 2
    )
    assert "cannot be combined with --time-varying" in capsys.readouterr().err


def test_models_written_before_the_frozen_fields_still_load(wcofs_model, tmp_path):
    copy = tmp_path / "old"
    shutil.copytree(wcofs_model.path, copy)
    doc = json.loads((copy / "model.json").read_text())
    for key in ("frozen_time", "time_sampling", "time_mean_window"):
        del doc["meta"][key]
    (copy / "model.json").write_text(json.dumps(doc))
    meta = load_model(copy).meta
    assert meta.frozen_time == "2024-10-17T01:00:00Z"  # an old build froze its one record
    assert meta.time_sampling == "unknown" and meta.time_mean_window is None


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_driftloc_build_reads_each_real_layout(name, tmp_path, sample_ds):
    path = _write(LAYOUTS[name][0](sample_ds), tmp_path / f"{name}.nc")
    args = ["build", "--roms", path, "--out", str(tmp_path / "m"), "--integrator", "euler", "--samples", "1", "--json"]
    assert main(args) == 0
    assert _meta(tmp_path / "m")["n_cells"] > 1000


def test_driftloc_build_takes_a_series_three_ways(tmp_path, sample_ds, capsys):
    older, newer = forecast_cycles(sample_ds)
    (tmp_path / "fc").mkdir()
    a = _write(older, tmp_path / "fc" / "cycle-a.nc")
    b = _write(newer, tmp_path / "fc" / "cycle-b.nc")
    common = ["--time-varying", "--dt", "3600", "--integrator", "euler", "--samples", "1", "--json"]
    spellings = {
        "listed": ["--roms", a, b],
        "repeated": ["--roms", a, "--roms", b],
        "glob": ["--roms", str(tmp_path / "fc" / "*.nc")],
    }
    chains = {}
    for label, roms in spellings.items():
        out = tmp_path / label
        assert main(["build", *roms, "--out", str(out), *common]) == 0, capsys.readouterr().err
        meta = _meta(out)
        assert meta["source"] == "cycle-a.nc,cycle-b.nc"
        # 1 h steps between the 4 hourly records of the series: 3 steps
        assert meta["record_times"] == [f"2024-10-17T0{h}:00:00Z" for h in range(1, 4)]
        assert meta["frozen_time"] is None and meta["source_records"] == 4
        chains[label] = load_model(out).chain
    for chain in chains.values():
        np.testing.assert_array_equal(chain.u, chains["listed"].u)
    # the newer cycle's values, not the stale overlap of the older one
    whole = tmp_path / "whole"
    assert main(["build", "--roms", _write(sample_ds, tmp_path / "whole.nc"), "--out", str(whole), *common]) == 0
    np.testing.assert_allclose(chains["glob"].u, load_model(whole).chain.u, atol=1e-12)
    capsys.readouterr()
    assert main(["build", "--roms", str(tmp_path / "none" / "*.nc"), "--out", str(tmp_path / "n")]) == 2
    err = capsys.readouterr().err
    assert "no file matches this pattern" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "argv",
    [
        ["build", "--roms", "a.nc", "--out", "m", "b.nc"],  # files after another option
        ["build", "a.nc", "b.nc", "--out", "m"],  # no --roms at all
        ["build", "--out", "m", "--roms"],  # --roms without a file
    ],
    ids=["after-another-option", "without-roms", "roms-empty"],
)
def test_driftloc_build_says_how_to_give_several_files(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    (line,) = [ln for ln in capsys.readouterr().err.splitlines() if "error:" in ln]
    assert line.endswith(
        "--roms A.nc B.nc), each after its own --roms (--roms A.nc --roms B.nc), or as a quoted "
        "glob (--roms 'dir/*.nc')"
    ), line


def test_other_argument_errors_get_no_files_hint(capsys):
    for argv in (["build", "--roms", "a.nc", "--out", "m", "--dt", "x"], ["analyze", "m", "extra"]):
        with pytest.raises(SystemExit):
            main(argv)
        assert "several ROMS files" not in capsys.readouterr().err
