"""Model artifacts: round trip, checksums, tampering and version checks."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from driftloc.errors import ModelError
from driftloc.model import load_model, read_meta, save_model


def test_round_trip_keeps_chain_and_analysis(wcofs_model):
    loaded = load_model(wcofs_model.path)
    assert loaded.checksum == wcofs_model.checksum
    assert loaded.meta == wcofs_model.meta
    assert (loaded.chain.P[0] != wcofs_model.chain.P[0]).nnz == 0
    np.testing.assert_array_equal(loaded.chain.grid.index, wcofs_model.chain.grid.index)
    # every rho point's position (land too) survives, for maps and cell outlines
    np.testing.assert_array_equal(loaded.chain.grid.full_positions()[0], wcofs_model.chain.grid.grid_x)
    np.testing.assert_array_equal(loaded.groups.attractor, wcofs_model.groups.attractor)
    assert loaded.groups.transient_groups == wcofs_model.groups.transient_groups
    assert (loaded.groups.absorption != wcofs_model.groups.absorption).nnz == 0
    assert loaded.groups.summary() == wcofs_model.groups.summary()
    meta = loaded.meta
    assert meta.depth == 0.0 and meta.dt == 43200.0 and meta.rule == "sampling"
    assert meta.valid_from == "2024-10-17T01:00:00Z"
    assert meta.covers(-124.5, 44.5) and not meta.covers(-118.0, 33.6)


def test_corrupt_or_tampered_files_are_refused(wcofs_model, tmp_path):
    for victim in ("P_000.npz", "cells.nc", "absorption.npz"):
        copy = tmp_path / victim
        shutil.copytree(wcofs_model.path, copy)
        data = bytearray((copy / victim).read_bytes())
        data[len(data) // 2] ^= 0xFF
        (copy / victim).write_bytes(bytes(data))
        with pytest.raises(ModelError, match=f"checksum mismatch for {victim}"):
            load_model(copy)


def test_registry_checksum_pins_metadata(wcofs_model, tmp_path):
    copy = tmp_path / "m"
    shutil.copytree(wcofs_model.path, copy)
    doc = json.loads((copy / "model.json").read_text())
    doc["meta"]["r"] = 0.99
    (copy / "model.json").write_text(json.dumps(doc))
    load_model(copy)  # self-consistent files still load ...
    with pytest.raises(ModelError, match="differs from the registered"):
        load_model(copy, expected_checksum=wcofs_model.checksum)  # ... but not as the registered model


def test_incompatible_or_missing(wcofs_model, tmp_path):
    copy = tmp_path / "m"
    shutil.copytree(wcofs_model.path, copy)
    doc = json.loads((copy / "model.json").read_text())
    doc["format_version"] = 999
    (copy / "model.json").write_text(json.dumps(doc))
    with pytest.raises(ModelError, match="format version 999"):
        read_meta(copy)
    with pytest.raises(ModelError, match="not a driftloc model"):
        load_model(tmp_path / "nothing")
    (copy / "model.json").write_text("{not json")
    with pytest.raises(ModelError, match="unreadable"):
        load_model(copy)
    shutil.rmtree(copy)
    shutil.copytree(wcofs_model.path, copy)
    (copy / "P_000.npz").unlink()
    with pytest.raises(ModelError, match="missing file P_000.npz"):
        load_model(copy)


def test_save_replaces_atomically(wcofs_model, tmp_path):
    out = tmp_path / "m"
    first = save_model(wcofs_model, out)
    second = save_model(wcofs_model, out)
    assert load_model(out).checksum == second.checksum
    assert first.path == second.path
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "m"]
    assert leftovers == []


def test_cells_file_reads_as_xarray_decodes_it(wcofs_model, tmp_path):
    """load_model reads cells.nc with netCDF4 alone (no xarray import): every variable and
    attribute must come out as xarray decodes the file it wrote, record times included."""
    import xarray as xr

    from driftloc.model import CELLS_FILE, _read_cells

    def same_as_xarray(path):
        cells, attrs = _read_cells(path)
        with xr.open_dataset(path, engine="netcdf4") as ds:
            assert set(cells) == set(ds.variables)
            for name in ds.variables:
                np.testing.assert_array_equal(cells[name], ds[name].values, err_msg=name)
                assert cells[name].dtype == ds[name].dtype, name
            assert attrs == ds.attrs
        return cells

    same_as_xarray(wcofs_model.path / CELLS_FILE)
    # record times as xarray encodes other spacings: minutes, sub-second, a missing time (NaT)
    for times in (
        ["2024-10-17T01:00", "2024-10-17T02:30", "2024-10-18T13:00"],
        ["2024-10-17T01:00:00.5"],
        ["NaT"],
        ["2024-10-17T00:00", "2024-10-17T12:00"],
    ):
        path = tmp_path / "t.nc"
        xr.Dataset({"record_time": ("record", np.array(times, dtype="datetime64[ns]"))}).to_netcdf(path, engine="netcdf4")
        assert same_as_xarray(path)["record_time"].dtype == np.dtype("datetime64[ns]")
