"""Ensemble forecasts: a member dimension (``ensemble_member``, or ``realization`` by CF standard
name) read as members, one layer each (:func:`driftloc.readers.read_members`).

No real ensemble file is shipped: the files here are the real Arctic-20 km currents (tests/data)
with members made by the test, member k = the file's currents scaled by (1 + 0.1 k), so which
member a layer holds is known exactly.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from driftloc.errors import RomsError
from driftloc.readers import count_members, read_layer, read_members

ARCTIC = Path(__file__).parent / "data" / "cf_grid" / "Arctic20_1to5Feb_2016_top100m.nc"
K = 3


def _ensemble(path: Path, dim: str = "ensemble_member", hole: bool = False) -> Path:
    with xr.open_dataset(ARCTIC, decode_times=False) as ds:
        ds = ds.isel(depth=slice(0, 3)).load()
    scale = xr.DataArray(1.0 + 0.1 * np.arange(K), dims=dim)
    for name in ("u", "v"):
        attrs = ds[name].attrs
        var = (ds[name] * scale).transpose("time", dim, "depth", "Y", "X")
        if hole and name == "u":
            var = var.copy()
            var[:, 2, :, 10, 10] = np.nan  # a cell missing in member 2 only
        ds[name] = var.assign_attrs(attrs)
        ds[name].encoding = {"dtype": "float32"}
    ds = ds.assign_coords({dim: (dim, np.arange(K), {"standard_name": "realization"} if dim == "realization" else {})})
    ds.to_netcdf(path)
    return path


def _quiet(fn, *args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kw)


@pytest.mark.parametrize("dim", ["ensemble_member", "realization"])
def test_members_are_read_one_layer_each(tmp_path, dim):
    path = _ensemble(tmp_path / "eps.nc", dim)
    assert count_members(path) == (dim, K)
    members = _quiet(read_members, path, depth=3.0)
    base = _quiet(read_layer, ARCTIC, depth=3.0)
    assert len(members) == K
    for k, layer in enumerate(members):
        assert layer.attrs["member"] == str(k) and layer.attrs["members"] == str(K) and layer.attrs["member_dim"] == dim
        assert layer.u.shape == base.u.shape
        np.testing.assert_allclose(layer.u[:, ~base.land], (1 + 0.1 * k) * base.u[:, ~base.land], rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(layer.land, base.land)
        np.testing.assert_array_equal(layer.times, base.times)


def test_one_member_by_index_and_member_zero_by_default(tmp_path):
    path = _ensemble(tmp_path / "eps.nc")
    first = _quiet(read_layer, path, depth=3.0)
    second = _quiet(read_layer, path, depth=3.0, member=1)
    assert first.attrs["member"] == "0" and second.attrs["member"] == "1"
    water = ~first.land
    np.testing.assert_allclose(second.u[:, water], 1.1 * first.u[:, water], rtol=1e-5, atol=1e-6)
    with pytest.raises(RomsError, match="member 3 is out of range: the file holds 3 members along 'ensemble_member'"):
        _quiet(read_layer, path, depth=3.0, member=3)
    with pytest.raises(RomsError, match="no ensemble member dimension"):
        _quiet(read_layer, ARCTIC, depth=3.0, member=1)


def test_members_share_their_cells(tmp_path):
    """A cell missing in one member is land in every member's layer: the K chains share cells."""
    members = _quiet(read_members, _ensemble(tmp_path / "eps.nc", hole=True), depth=3.0)
    assert all(m.land[10, 10] for m in members)
    assert _quiet(read_layer, tmp_path / "eps.nc", depth=3.0, member=0).land[10, 10] == False  # noqa: E712


def test_a_single_forecast_is_one_member():
    members = _quiet(read_members, ARCTIC, depth=3.0)
    assert len(members) == 1 and "member" not in members[0].attrs
    assert count_members(ARCTIC) is None


def test_build_of_a_member_records_it(tmp_path):
    from driftloc.build import build_model

    path = _ensemble(tmp_path / "eps.nc")
    lines: list[str] = []
    model = _quiet(build_model, path, out=tmp_path / "m", depth=3.0, samples=1, member=2, log=lines.append)
    assert model.meta.forecast["member"] == "2" and model.meta.forecast["members"] == "3"
    assert any("member 2 of 3 along 'ensemble_member'" in line for line in lines)
