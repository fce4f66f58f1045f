"""Rebuild jobs and the watcher take every reader's files: a CF gridded forecast (a horizontal cut
of the real MET Norway Arctic-20 km file, tests/data) and the real CROCO pair with its grid file
and a time origin, locally and through OPeNDAP; the registry records the reader and the variables
of each model. Each test owns a fresh database."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from sqlalchemy import select

from service.jobs.queue import get_job
from service.jobs.rebuild import KIND, ForecastReading, InlineBuilder, RebuildJob, queue
from service.jobs.schemas import RebuildRequest
from service.jobs.watch import Watcher
from service.jobs.worker import Worker
from service.schemas import ModelOut
from service.storage.tables import ModelRecord

DATA = Path(__file__).resolve().parents[1] / "data"
ARCTIC = DATA / "cf_grid" / "Arctic20_1to5Feb_2016_top100m.nc"
HIS, GRD = DATA / "croco" / "croco_his.nc", DATA / "croco" / "croco_grd.nc"
ORIGIN = "2000-01-01T00:00:00"


def _arctic_cut(dest: Path) -> Path:
    """A 20 x 30 cell cut of the real Arctic-20 km file at 0-10 m (a small, fast model)."""
    with xr.open_dataset(ARCTIC, decode_times=False) as ds:
        ds.isel(Y=slice(10, 30), X=slice(30, 60), depth=slice(0, 3)).load().to_netcdf(dest)
    return dest


@pytest.fixture
def worker(fresh_services) -> Worker:
    return Worker(fresh_services.sessions, {KIND: RebuildJob(fresh_services, InlineBuilder())})


def _records(services) -> dict[str, ModelRecord]:
    with services.sessions() as s:
        return {r.name: r for r in s.scalars(select(ModelRecord))}


def test_watched_directories_of_each_family_build_and_record_their_reader(fresh_services, worker):
    forecasts = fresh_services.settings.forecast_dir
    (forecasts / "arctic").mkdir()
    (forecasts / "croco").mkdir()
    _arctic_cut(forecasts / "arctic" / "arctic20.nc")
    shutil.copy(HIS, forecasts / "croco" / "croco_his.nc")
    shutil.copy(GRD, forecasts / "croco" / "croco_grd.nc")
    common = {"depths": [0.0], "dt": 43200.0, "validity_s": 86400.0, "settle_s": 0}
    cf = Watcher(fresh_services.sessions, forecasts / "arctic", **common)
    croco = Watcher(
        fresh_services.sessions,
        forecasts / "croco",
        reading=ForecastReading(grid=str(forecasts / "croco" / "croco_grd.nc"), time_origin=ORIGIN),
        **common,
    )
    (job_cf,) = cf.scan()
    (job_croco,) = croco.scan()  # the grid file is not a forecast: one job
    assert job_croco.payload["files"] == [str(forecasts / "croco" / "croco_his.nc")]
    assert job_croco.payload["reading"]["grid"] == str(forecasts / "croco" / "croco_grd.nc")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert worker.drain() == 2
    for job in (job_cf, job_croco):
        with fresh_services.sessions() as s:
            done = get_job(s, job.id)
        assert done.state == "done", done.error
    records = _records(fresh_services)
    assert (records["arctic20-0m"].reader, records["arctic20-0m"].forecast_variables) == ("cf", "u/v")
    assert (records["croco_his-0m"].reader, records["croco_his-0m"].forecast_variables) == ("croco", "u/v")
    out = ModelOut.from_row(records["croco_his-0m"], loaded=False)
    assert out.reader == "croco" and out.forecast_variables == "u/v"
    assert records["croco_his-0m"].valid_from.isoformat().startswith("2000-01-01")


def test_a_croco_rebuild_without_time_origin_fails_naming_it(fresh_services, worker):
    forecasts = fresh_services.settings.forecast_dir
    shutil.copy(HIS, forecasts / "croco_his.nc")
    with fresh_services.sessions() as s:
        job = queue(s, fresh_services.settings, RebuildRequest(roms="croco_his.nc", depths=[0.0]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        worker.drain()
    with fresh_services.sessions() as s:
        failed = get_job(s, job.id)
    assert failed.state == "failed" and "--time-origin" in failed.error


def test_rebuild_request_grid_must_lie_in_the_forecast_directory(fresh_services, tmp_path):
    from service.errors import InvalidInput

    forecasts = fresh_services.settings.forecast_dir
    shutil.copy(HIS, forecasts / "croco_his.nc")
    shutil.copy(GRD, tmp_path / "outside_grd.nc")
    request = RebuildRequest(roms="croco_his.nc", grid=str(tmp_path / "outside_grd.nc"), time_origin=ORIGIN)
    with fresh_services.sessions() as s, pytest.raises(InvalidInput, match="not inside the forecast directory"):
        queue(s, fresh_services.settings, request)


def test_the_watcher_takes_remote_files_of_each_family(fresh_services, worker, tmp_path):
    """A THREDDS catalogue whose datasets a local pydap server serves: the CF cut (read
    remotely) and a CROCO history file with its remote grid file."""
    from service.jobs.sources import CatalogSource
    from tests.support.dataservers import http_file_server, pydap_server
    from tests.test_readers_build import _dap_copy

    data = tmp_path / "dap"
    data.mkdir()
    _dap_copy(_arctic_cut(tmp_path / "arctic20.nc"), data / "arctic20.nc")
    _dap_copy(HIS, data / "croco_his.nc")
    _dap_copy(GRD, data / "croco_grd.nc")
    www = tmp_path / "www"
    www.mkdir()
    with pydap_server(data) as dap:
        datasets = "".join(
            f'<dataset name="{n}" urlPath="{n}"><serviceName>odap</serviceName></dataset>'
            for n in ("arctic20.nc", "croco_his.nc", "croco_grd.nc")
        )
        (www / "catalog.xml").write_text(
            '<?xml version="1.0"?>\n<catalog xmlns="http://www.unidata.ucar.edu/namespaces/thredds/InvCatalog/v1.0">'
            f'<service name="odap" serviceType="OPeNDAP" base="{dap}/"/><dataset name="all">{datasets}</dataset></catalog>'
        )
        with http_file_server(www) as base:
            common = {"depths": [0.0], "dt": 43200.0, "validity_s": 86400.0}
            cf = Watcher(fresh_services.sessions, CatalogSource(f"{base}/catalog.xml", match="arctic*"), **common)
            croco = Watcher(
                fresh_services.sessions,
                CatalogSource(f"{base}/catalog.xml", match="croco*"),
                reading=ForecastReading(grid=f"{dap}/croco_grd.nc", time_origin=ORIGIN),
                **common,
            )
            jobs = cf.scan() + croco.scan()
            assert [j.payload["files"] for j in jobs] == [[f"{dap}/arctic20.nc"], [f"{dap}/croco_his.nc"]]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                assert worker.drain() == 2
    records = _records(fresh_services)
    assert {r.reader for r in records.values()} == {"cf", "croco"}
    assert all(np.isfinite(r.n_cells) and r.n_cells > 0 for r in records.values())
