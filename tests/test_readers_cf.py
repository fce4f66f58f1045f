"""The CF reader on real data: MET Norway's Arctic-20 km forecast (tests/data/cf_grid/), a ROMS run
post-processed to z-levels on a polar-stereographic grid with x_/y_sea_water_velocity along the
projection's axes; plus small CF files written here for the other grid kinds.

The references are the test's own: the rotation of a north-polar stereographic grid is analytic
(the grid's +X axis points along (cos d, -sin d) east/north, d = lon - lon_0), the depth between two
levels is their linear mix, and the native-ROMS-like file is written here from the file's values.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from driftloc.build import build_model
from driftloc.errors import RomsError
from driftloc.readers import read_layer

DATA = Path(__file__).parent / "data"
ARCTIC = DATA / "cf_grid" / "Arctic20_1to5Feb_2016_top100m.nc"
LON_0, LAT_TS, R_EARTH = 58.0, 60.0, 6_371_000.0


def _quiet(**kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_layer(ARCTIC, **kw)


@pytest.fixture(scope="module")
def raw():
    """The file's own grid-axis velocities at 10 m (a level) and its positions from the projection."""
    import pyproj

    ds = xr.open_dataset(ARCTIC, decode_times=False)
    crs = pyproj.CRS.from_proj4(ds.polar_stereographic.attrs["proj4_string"])
    X, Y = np.meshgrid(ds.X.values.astype(float) * 1000.0, ds.Y.values.astype(float) * 1000.0)
    lon, lat = pyproj.Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True).transform(X, Y)
    k = list(ds.depth.values).index(10.0)
    out = {
        "lon": lon,
        "lat": lat,
        "u": ds.u.values[:, k].astype(float),
        "v": ds.v.values[:, k].astype(float),
        "u_all": ds.u.values.astype(float),
        "v_all": ds.v.values.astype(float),
        "depth": ds.depth.values.astype(float),
        "mask": ds.mask.values > 0.5,
        "times": ds.time.values,
    }
    ds.close()
    return out


def _analytic_east_north(u, v, lon):
    d = np.deg2rad(lon - LON_0)
    return u * np.cos(d) + v * np.sin(d), -u * np.sin(d) + v * np.cos(d)


def test_arctic20_is_read_by_the_cf_reader_with_positions_from_the_projection(raw):
    with pytest.warns(UserWarning, match="from the positions its grid mapping gives"):
        layer = read_layer(ARCTIC, depth=10.0)
    assert layer.attrs["reader"] == "cf" and layer.attrs["velocity"] == "u/v"
    assert layer.attrs["grid"] == "projected" and "+proj=stere" in layer.attrs["crs"]
    assert layer.u.shape == (5, 51, 91)
    assert str(layer.times[0]) == "2016-02-01T12:00:00" and str(layer.times[-1]) == "2016-02-05T12:00:00"
    np.testing.assert_allclose(layer.lon, raw["lon"], atol=1e-9)
    np.testing.assert_allclose(layer.lat, raw["lat"], atol=1e-9)
    # land: the mask, and nothing else at 10 m on this file (every water cell has currents)
    np.testing.assert_array_equal(layer.land, ~raw["mask"] | ~np.isfinite(raw["u"][0]))
    assert 0.05 < layer.land.mean() < 0.15


def test_arctic20_velocities_are_rotated_to_east_north(raw):
    layer = _quiet(depth=10.0)
    east, north = _analytic_east_north(raw["u"], raw["v"], raw["lon"])
    water = ~layer.land
    np.testing.assert_allclose(layer.u[:, water], east[:, water], atol=1e-6)
    np.testing.assert_allclose(layer.v[:, water], north[:, water], atol=1e-6)
    # the rotation is not the identity here: the grid spans lon -10 .. 52 E, 6 .. 68 degrees from lon_0
    assert np.nanmax(np.abs(layer.u - raw["u"])) > 0.05


def test_a_depth_between_levels_is_interpolated(raw):
    layer = _quiet(depth=20.0)
    k15, k25 = list(raw["depth"]).index(15.0), list(raw["depth"]).index(25.0)
    u20 = 0.5 * (raw["u_all"][:, k15] + raw["u_all"][:, k25])
    v20 = 0.5 * (raw["v_all"][:, k15] + raw["v_all"][:, k25])
    east, north = _analytic_east_north(u20, v20, raw["lon"])
    water = ~layer.land
    np.testing.assert_allclose(layer.u[:, water], east[:, water], atol=1e-6)
    np.testing.assert_allclose(layer.v[:, water], north[:, water], atol=1e-6)
    with pytest.raises(RomsError, match="below the deepest level 100 m"):
        _quiet(depth=150.0)


def _roms_like(path: Path, raw: dict, u_axes, v_axes, water) -> Path:
    """The same currents as a native ROMS file: grid-axis u, v averaged onto C-grid faces,
    lon_rho/lat_rho, mask_rho, the grid's angle and pm/pn of the sphere's polar stereographic."""
    lon, lat = raw["lon"], raw["lat"]
    angle = -np.deg2rad(lon - LON_0)  # the xi axis, counter-clockwise from east
    k = (1.0 + np.sin(np.deg2rad(LAT_TS))) / (1.0 + np.sin(np.deg2rad(lat)))  # scale factor of the projection
    uf = np.where(water, u_axes, 0.0)
    vf = np.where(water, v_axes, 0.0)
    mask_u = water[:, :-1] & water[:, 1:]
    mask_v = water[:-1, :] & water[1:, :]
    u = np.where(mask_u, 0.5 * (uf[..., :-1] + uf[..., 1:]), 0.0)
    v = np.where(mask_v, 0.5 * (vf[..., :-1, :] + vf[..., 1:, :]), 0.0)
    t = (raw["times"] - raw["times"][0]) + raw["times"][0]
    ds = xr.Dataset(
        {
            "u": (("ocean_time", "eta_u", "xi_u"), u, {"units": "m s-1"}),
            "v": (("ocean_time", "eta_v", "xi_v"), v, {"units": "m s-1"}),
            "lon_rho": (("eta_rho", "xi_rho"), lon),
            "lat_rho": (("eta_rho", "xi_rho"), lat),
            "mask_rho": (("eta_rho", "xi_rho"), water.astype(float)),
            "mask_u": (("eta_u", "xi_u"), mask_u.astype(float)),
            "mask_v": (("eta_v", "xi_v"), mask_v.astype(float)),
            "angle": (("eta_rho", "xi_rho"), angle, {"units": "radians"}),
            "pm": (("eta_rho", "xi_rho"), k / 20_000.0),
            "pn": (("eta_rho", "xi_rho"), k / 20_000.0),
        },
        coords={"ocean_time": ("ocean_time", t, {"units": "seconds since 1970-01-01 00:00:00"})},
        attrs={"type": "ROMS/TOMS history file (written by driftloc's tests from Arctic-20 km)"},
    )
    ds.to_netcdf(path)
    return path


def test_arctic20_build_equals_a_build_from_the_same_currents_as_native_roms(raw, tmp_path):
    """The CF reader's model and the ROMS reader's model of the same currents agree within the
    C-grid's interpolation (face averages and back): same cells, nearly the same chain."""
    water = raw["mask"] & np.isfinite(raw["u"][0])
    native = _roms_like(tmp_path / "arctic_roms.nc", raw, raw["u"], raw["v"], water)
    cf_layer = _quiet(depth=10.0)
    roms_layer = read_layer(native)
    assert roms_layer.attrs["reader"] == "roms"
    np.testing.assert_array_equal(cf_layer.land, roms_layer.land)
    np.testing.assert_allclose(roms_layer.dx, cf_layer.dx, rtol=0.01)  # pm/pn vs great-circle sizes
    w = ~cf_layer.land
    du = np.hypot(roms_layer.u - cf_layer.u, roms_layer.v - cf_layer.v)[:, w]
    speed = np.hypot(cf_layer.u, cf_layer.v)[:, w]
    rel = float(np.sqrt(np.mean(du**2)) / np.sqrt(np.mean(speed**2)))
    assert rel < 0.2, f"velocity rms difference {rel:.3f} of the rms speed"  # measured 0.12: face averages

    kw = {"dt": 43200.0, "samples": 1}
    m_cf = build_model(ARCTIC, out=tmp_path / "cf", depth=10.0, **kw)
    m_roms = build_model(native, out=tmp_path / "roms", depth=0.0, **kw)
    assert m_cf.meta.forecast["reader"] == "cf" and m_roms.meta.forecast["reader"] == "roms"
    g_cf, g_roms = m_cf.chain.grid, m_roms.chain.grid
    np.testing.assert_array_equal(g_cf.index, g_roms.index)
    p, q = m_cf.chain.P[0].toarray(), m_roms.chain.P[0].toarray()
    tv = 0.5 * np.abs(p - q).sum(axis=1)
    same = float(np.mean(tv < 1e-9))
    # measured: 99.6 % of the 4037 rows identical, mean total variation 0.0034 (velocity rms 12 %)
    assert same > 0.95 and tv.mean() < 0.02, f"mean row TV {tv.mean():.4f}, identical rows {same:.3f}"
    ex_cf, ex_roms = m_cf.chain.exit_probability(0), m_roms.chain.exit_probability(0)
    assert abs(float(ex_cf.sum() - ex_roms.sum())) <= 0.1 * max(float(ex_cf.sum()), 1.0)

    # and the equivalence fails when the rotation is left out (the test can tell)
    unrotated = _roms_like(tmp_path / "unrotated.nc", raw, raw["u"], raw["v"], water)
    with xr.open_dataset(unrotated) as ds:
        ds = ds.load()
    ds["angle"][:] = 0.0
    ds.to_netcdf(tmp_path / "unrotated0.nc")
    wrong = read_layer(tmp_path / "unrotated0.nc")
    bad = np.hypot(wrong.u - cf_layer.u, wrong.v - cf_layer.v)[:, w]
    assert float(np.sqrt(np.mean(bad**2)) / np.sqrt(np.mean(speed**2))) > 2 * rel  # measured 0.70


def _lonlat_file(path: Path, two_d: bool, names=("uo", "vo"), positive="down", land_as_nan=True) -> Path:
    ny, nx, nz = 12, 14, 3
    lat1 = np.linspace(40.0, 42.2, ny)
    lon1 = np.linspace(-10.0, -7.4, nx)
    depth = np.array([0.5, 10.0, 30.0]) if positive == "down" else -np.array([0.5, 10.0, 30.0])
    u = np.broadcast_to((0.1 + 0.01 * np.arange(nz))[None, :, None, None], (2, nz, ny, nx)).copy()
    v = np.full((2, nz, ny, nx), -0.05)
    u[..., :3, :3] = np.nan if land_as_nan else 0.0
    v[..., :3, :3] = np.nan if land_as_nan else 0.0
    zdims = ("time", "depth", "lat", "lon")
    coords = {
        "time": ("time", [0.0, 24.0], {"units": "hours since 2024-01-01", "standard_name": "time"}),
        "depth": ("depth", depth, {"units": "m", "positive": positive}),
    }
    if two_d:
        LON, LAT = np.meshgrid(lon1, lat1)
        zdims = ("time", "depth", "y", "x")
        coords["nav_lon"] = (("y", "x"), LON, {"standard_name": "longitude", "units": "degrees_east"})
        coords["nav_lat"] = (("y", "x"), LAT, {"standard_name": "latitude", "units": "degrees_north"})
    else:
        coords["lat"] = ("lat", lat1, {"standard_name": "latitude", "units": "degrees_north"})
        coords["lon"] = ("lon", lon1, {"standard_name": "longitude", "units": "degrees_east"})
    un, vn = names
    ds = xr.Dataset({un: (zdims, u, {"units": "m s-1"}), vn: (zdims, v, {"units": "m s-1"})}, coords=coords)
    ds.to_netcdf(path)
    return path


@pytest.mark.parametrize("two_d", [False, True])
@pytest.mark.parametrize("names", [("uo", "vo"), ("water_u", "water_v")])
def test_lonlat_grids_with_common_names(tmp_path, two_d, names):
    path = _lonlat_file(tmp_path / "c.nc", two_d, names)
    layer = read_layer(path, depth=5.0)
    assert layer.attrs["reader"] == "cf" and layer.attrs["grid"] == ("lonlat-2d" if two_d else "lonlat-1d")
    # 5 m lies between 0.5 m (u 0.10) and 10 m (u 0.11): 0.1 + 0.01 * 4.5 / 9.5
    np.testing.assert_allclose(layer.u[0, 5, 5], 0.1 + 0.01 * 4.5 / 9.5)
    np.testing.assert_allclose(layer.v[0, 5, 5], -0.05)
    assert layer.land[:3, :3].all() and layer.land.sum() == 9  # land from the missing values
    assert str(layer.times[1]) == "2024-01-02T00:00:00"
    dy_expected = 2.2 / 11 * np.pi / 180 * 6_371_008.8
    np.testing.assert_allclose(np.median(layer.dy), dy_expected, rtol=1e-3)


def test_longitudes_0_to_360_are_degrees_east_in_plus_minus_180(tmp_path):
    path = _lonlat_file(tmp_path / "c.nc", False, ("water_u", "water_v"))
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    ds = ds.assign_coords(lon=ds.lon + 360.0)  # HYCOM writes 0..360
    ds.to_netcdf(tmp_path / "h.nc")
    layer = read_layer(tmp_path / "h.nc", depth=5.0)
    np.testing.assert_allclose(layer.lon[0], np.linspace(-10.0, -7.4, 14), atol=1e-9)
    np.testing.assert_allclose(layer.u, read_layer(path, depth=5.0).u, equal_nan=True)


def test_z_positive_up_is_read_as_heights(tmp_path):
    layer = read_layer(_lonlat_file(tmp_path / "up.nc", False, positive="up"), depth=20.0)
    np.testing.assert_allclose(layer.u[0, 5, 5], 0.11 + 0.01 * 0.5)


def test_land_from_a_mask_variable(tmp_path):
    path = _lonlat_file(tmp_path / "m.nc", False, land_as_nan=False)
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    mask = np.ones((12, 14))
    mask[:3, :3] = 0.0
    ds["mask"] = (("lat", "lon"), mask, {"option_0": "land", "option_1": "water"})
    ds.to_netcdf(tmp_path / "m2.nc")
    layer = read_layer(tmp_path / "m2.nc", depth=0.0)
    assert layer.attrs["land"].startswith("mask") and layer.land.sum() == 9
    # without the mask, the zero velocities on land would count as water
    assert read_layer(path, depth=0.0).land.sum() == 0


def test_reader_can_be_forced_and_unknown_files_say_so(tmp_path):
    path = _lonlat_file(tmp_path / "c.nc", False)
    with pytest.raises(RomsError, match="missing .lon_rho.*--grid"):
        read_layer(path, reader="roms")
    xr.Dataset({"temp": (("y", "x"), np.zeros((3, 3)))}).to_netcdf(tmp_path / "t.nc")
    with pytest.raises(RomsError, match="no reader recognises this file.*--reader"):
        read_layer(tmp_path / "t.nc")
    with pytest.raises(RomsError, match="unknown reader 'hycom'"):
        read_layer(path, reader="hycom")
