"""The CROCO reader on the real Benguela pair (tests/data/croco/): the history file's time has no
calendar origin (``--time-origin`` gives it); its grid is also in croco_grd.nc (``--grid``: the
test strips the history file's grid variables to need it). Record 0 is the model at rest (all
currents 0); record 1, three days later, moves. The reference is the files read here with xarray."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from driftloc.errors import RomsError
from driftloc.readers import read_layer

DATA = Path(__file__).parent / "data" / "croco"
HIS, GRD = DATA / "croco_his.nc", DATA / "croco_grd.nc"
ORIGIN = "2000-01-01T00:00:00"


def _read(**kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_layer(HIS, **kw)


def test_a_history_file_without_its_grid_needs_the_grid_file(tmp_path):
    with xr.open_dataset(HIS, decode_times=False) as ds:
        ds = ds.load()
    stripped = tmp_path / "his_nogrid.nc"
    ds.drop_vars(["mask_rho", "angle", "pm", "pn", "h"]).to_netcdf(stripped)
    with pytest.raises(RomsError, match=r"missing \['mask_rho'\].*--grid FILE"):
        read_layer(stripped, time_origin=ORIGIN)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        layer = read_layer(stripped, grid=GRD, time_origin=ORIGIN)
    whole = _read(time_origin=ORIGIN)
    assert layer.attrs["reader"] == "croco"
    np.testing.assert_array_equal(layer.land, whole.land)
    np.testing.assert_allclose(layer.u, whole.u, rtol=1e-6, equal_nan=True)


def test_a_time_axis_without_origin_is_refused_naming_time_origin():
    with pytest.raises(RomsError, match=r"'time' has units 'second' with no calendar origin.*--time-origin"):
        _read(grid=GRD)


def test_croco_pair_is_read_with_the_grid_file_and_the_given_origin():
    with pytest.warns(UserWarning, match="s-levels stop at s = -0.922"):
        layer = read_layer(HIS, grid=GRD, time_origin=ORIGIN)
    assert layer.attrs["reader"] == "croco" and layer.attrs["reader_reason"] == "type 'CROCO history file'"
    assert layer.attrs["velocity"] == "u/v" and layer.attrs["vertical"] == "s_rho"
    assert [str(t) for t in layer.times] == ["2000-01-01T00:00:00", "2000-01-04T00:00:00"]  # 0 and 259200 s
    with xr.open_dataset(GRD) as g, xr.open_dataset(HIS) as h:
        np.testing.assert_array_equal(layer.land, g.mask_rho.values < 0.5)
        np.testing.assert_allclose(layer.dx, 1.0 / g.pm.values)
        np.testing.assert_allclose(layer.lon, h.lon_rho.values.astype(float))
        # depth 0 is above the file's top level (s index 2): its currents, averaged to rho points
        # and rotated by the grid's angle, on a water cell with water on every side
        j, i = 20, 20
        assert g.mask_rho.values[j - 1 : j + 2, i - 1 : i + 2].all()
        assert not h.u.values[0].any()  # record 0: at rest
        u = 0.5 * (h.u.values[1, 2, j, i - 1] + h.u.values[1, 2, j, i])
        v = 0.5 * (h.v.values[1, 2, j - 1, i] + h.v.values[1, 2, j, i])
        a = g.angle.values[j, i]
    assert abs(u) > 1e-4
    np.testing.assert_allclose(layer.u[1, j, i], u * np.cos(a) - v * np.sin(a), rtol=1e-5)
    np.testing.assert_allclose(layer.v[1, j, i], u * np.sin(a) + v * np.cos(a), rtol=1e-5)


def test_croco_levels_use_cs_rho_and_the_files_hc(tmp_path):
    """Cs_rho is CROCO's Cs_r: at a depth inside the three levels the value is their interpolation."""
    layer_top = _read(grid=GRD, time_origin=ORIGIN, depth=0.0)
    with xr.open_dataset(HIS) as h, xr.open_dataset(GRD) as g:
        hh = g.h.values
        s, cs, hc = h.s_rho.values, h.Cs_rho.values, float(h.hc.values)
        zeta = h.zeta.values[1]
        moving = np.abs(h.u.values[1]).min(axis=0) > 1e-3  # the face west of each rho point
    # Vtransform 2 depth of the top level (index 2) of the deepest water cell that moves
    water = (g.mask_rho.values > 0.5) & np.pad(moving, ((0, 0), (1, 0)))
    j, i = np.unravel_index(np.argmax(np.where(water, hh, 0)), hh.shape)
    z0 = (hc * s[2] + hh[j, i] * cs[2]) / (hc + hh[j, i])
    top_depth = -(zeta[j, i] + (zeta[j, i] + hh[j, i]) * z0)
    assert top_depth > 500
    shallower = _read(grid=GRD, time_origin=ORIGIN, depth=float(top_depth) - 10.0)
    np.testing.assert_allclose(shallower.u[1, j, i], layer_top.u[1, j, i], rtol=1e-6)
    deeper = _read(grid=GRD, time_origin=ORIGIN, depth=float(top_depth) + 20.0)
    assert deeper.u[1, j, i] != pytest.approx(layer_top.u[1, j, i], rel=1e-3)


def test_a_roms_file_without_coordinates_takes_them_from_grid(tmp_path):
    """--grid serves ROMS files too: the WCOFS sample stripped of its coordinates and masks."""
    from driftloc.sample import sample_path

    with xr.open_dataset(sample_path(), decode_times=False) as ds:
        ds = ds.load()
    grid_vars = [n for n in ds.variables if n.startswith(("lon_", "lat_", "mask_")) or n == "angle"]
    ds.drop_vars(grid_vars).to_netcdf(tmp_path / "his.nc")
    ds[grid_vars].to_netcdf(tmp_path / "grd.nc")
    with pytest.raises(RomsError, match="--grid"):
        read_layer(tmp_path / "his.nc")
    layer = read_layer(tmp_path / "his.nc", grid=tmp_path / "grd.nc")
    whole = read_layer(sample_path())
    assert layer.attrs["reader"] == "roms"
    np.testing.assert_array_equal(layer.u, whole.u)
    np.testing.assert_array_equal(layer.land, whole.land)


def test_time_origin_replaces_an_existing_origin_with_a_warning(tmp_path):
    from driftloc.sample import sample_path

    with pytest.warns(UserWarning, match="replaced by 'seconds since 2016-01-02T00:00:00'"):
        layer = read_layer(sample_path(), time_origin="2016-01-02")
    assert str(read_layer(sample_path()).times[0] + np.timedelta64(1, "D")) == str(layer.times[0])


def test_a_model_at_rest_has_a_json_summary(tmp_path):
    """Record 0 (no current): open edges but no cell leaves; the summary stays JSON (no NaN),
    which PostgreSQL's JSONB column of the registry requires."""
    import json

    from driftloc.build import build_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = build_model(HIS, out=tmp_path / "m", grid=GRD, time_origin=ORIGIN, samples=1)
    leaving = model.groups.summary()["leaving"]
    assert leaving["cells_that_can_leave"] == 0 and leaving["median_exit_steps"] is None
    json.dumps(model.groups.summary(), allow_nan=False)
