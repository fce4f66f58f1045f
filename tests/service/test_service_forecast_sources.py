"""The rebuild watcher on a local S3 (moto) holding the sample in NOAA's OFS layout: new cycles
are fetched on each look and queue their rebuilds; with ``series`` one time-varying model of the
watched files, which the registry then picks for a log of those days."""

from __future__ import annotations

import datetime as dt

import pytest
import xarray as xr

pytest.importorskip("s3fs")

from service.jobs.sources import S3OfsSource  # noqa: E402
from service.jobs.watch import Watcher  # noqa: E402
from service.storage.tables import ForecastFile, Job  # noqa: E402
from tests.support.dataservers import SAMPLE, moto_s3, ofs_key, public_bucket, s3_client  # noqa: E402


def _cycle(path, shift_h: int) -> bytes:
    """The sample with its record times moved by ``shift_h`` hours (a later cycle)."""
    ds = xr.open_dataset(SAMPLE, decode_times=False)
    ds["ocean_time"] = ds["ocean_time"] + 3600.0 * shift_h
    ds.to_netcdf(path)
    ds.close()
    return path.read_bytes()


@pytest.fixture()
def s3(tmp_path, monkeypatch):
    with moto_s3() as endpoint:
        client = s3_client(endpoint)
        public_bucket(client, "noaa-nos-ofs-pds")
        monkeypatch.setenv("DRIFTLOC_S3_ENDPOINT_URL", endpoint)
        monkeypatch.setenv("DRIFTLOC_CACHE_DIR", str(tmp_path / "cache"))
        yield client


def _put(client, key: str, body: bytes) -> None:
    client.put_object(Bucket="noaa-nos-ofs-pds", Key=key, Body=body, ACL="public-read")


def test_s3_source_lists_the_days_of_the_ofs_layout(s3, tmp_path):
    _put(s3, ofs_key("wcofs", "20241017", 3, "n", 1), SAMPLE.read_bytes())
    _put(s3, ofs_key("wcofs", "20241010", 3, "n", 1), SAMPLE.read_bytes())  # too old for the lookback
    _put(s3, "wcofs/netcdf/2024/10/17/wcofs.t03z.20241017.stations.n001.nc", b"not a field file")
    src = S3OfsSource(
        "s3://noaa-nos-ofs-pds/wcofs/netcdf",
        lookback_days=1,
        match="*.fields.*.nc",
        now=lambda: dt.datetime(2024, 10, 18, 6, tzinfo=dt.UTC),
    )
    found = [f.location for f in src.listing()]
    assert found == ["s3://noaa-nos-ofs-pds/" + ofs_key("wcofs", "20241017", 3, "n", 1)]


def test_watcher_fetches_new_cycles_and_queues_one_series_rebuild(s3, tmp_path, fresh_services):
    sessions = fresh_services.sessions
    src = S3OfsSource(
        "s3://noaa-nos-ofs-pds/wcofs/netcdf",
        lookback_days=1,
        match="*.fields.*.nc",
        now=lambda: dt.datetime(2024, 10, 18, 6, tzinfo=dt.UTC),
    )
    first = ofs_key("wcofs", "20241017", 3, "n", 1)
    _put(s3, first, SAMPLE.read_bytes())
    w = Watcher(sessions, src, depths=[0.0], dt=3600.0, validity_s=0.0, series=True)
    jobs = w.scan()
    assert len(jobs) == 1 and jobs[0].payload["files"] == ["s3://noaa-nos-ofs-pds/" + first]
    assert jobs[0].payload["series"] is True
    assert w.scan() == [], "an unchanged bucket queues nothing"

    second = ofs_key("wcofs", "20241018", 3, "n", 1)
    _put(s3, second, _cycle(tmp_path / "c2.nc", 24))
    jobs = w.scan()
    assert len(jobs) == 1
    assert jobs[0].payload["files"] == ["s3://noaa-nos-ofs-pds/" + k for k in (first, second)]
    with sessions() as session:
        rows = session.query(ForecastFile).order_by(ForecastFile.id).all()
        assert [r.path.rsplit("/", 1)[1] for r in rows] == [first.rsplit("/", 1)[1], second.rsplit("/", 1)[1]]
        assert all(len(r.sha256) == 64 for r in rows)
        assert session.query(Job).count() == 2
    assert (tmp_path / "cache").exists(), "new cycles are fetched into the cache when found"


def test_series_rebuild_registers_one_chain_over_the_days_the_files_cover(fresh_services, tmp_path):
    """Two cycles in the watched directory, the second 3 h after the first (records 01-04 and
    04-07 h: one gapless series; a time-varying model refuses a gap longer than a step): the
    series job builds one time-varying model whose window spans both, and the registry picks it
    for a log starting in the second cycle's hours (a per-file model of the first would not
    cover it)."""
    from service.jobs.rebuild import KIND, InlineBuilder, RebuildJob
    from service.jobs.worker import Worker

    forecasts = tmp_path / "forecasts"
    (forecasts / "wcofs.t03z.20241017.fields.n001.nc").write_bytes(SAMPLE.read_bytes())
    _cycle(forecasts / "wcofs.t06z.20241017.fields.n001.nc", 3)
    w = Watcher(fresh_services.sessions, forecasts, depths=[0.0], dt=3600.0, validity_s=0.0, settle_s=0.0, series=True)
    jobs = w.scan()
    assert len(jobs) == 1 and len(jobs[0].payload["files"]) == 2
    worker = Worker(fresh_services.sessions, {KIND: RebuildJob(fresh_services, InlineBuilder())})
    assert worker.drain() == 1
    with fresh_services.sessions() as session:
        job = session.get(Job, jobs[0].id)
        assert str(getattr(job.state, "value", job.state)) == "done", job.error
        (built,) = job.result["built"]
        model = fresh_services.registry.pick(
            session, lon=-124.6, lat=44.4, depth=0.0, when=dt.datetime(2024, 10, 17, 5, 30, tzinfo=dt.UTC)
        )
        assert model.id == built["model_id"]
        assert model.valid_from == dt.datetime(2024, 10, 17, 1, tzinfo=dt.UTC)
        assert model.valid_to == dt.datetime(2024, 10, 17, 7, tzinfo=dt.UTC)  # the end of the last 1 h step


def test_catalogue_source_lists_the_opendap_datasets_and_queues_them(tmp_path, fresh_services):
    from service.jobs.sources import CatalogSource
    from tests.support.dataservers import dap_ready_sample, http_file_server, pydap_server

    data = tmp_path / "dap"
    dap_ready_sample(data / "wcofs.t03z.20241017.fields.n001.nc")
    www = tmp_path / "www"
    www.mkdir()
    with pydap_server(data) as dap:
        (www / "catalog.xml").write_text(
            '<?xml version="1.0"?>\n'
            '<catalog xmlns="http://www.unidata.ucar.edu/namespaces/thredds/InvCatalog/v1.0">\n'
            f'  <service name="odap" serviceType="OPeNDAP" base="{dap}/"/>\n'
            '  <dataset name="wcofs">\n'
            '    <dataset name="n001" urlPath="wcofs.t03z.20241017.fields.n001.nc"><serviceName>odap</serviceName>'
            "<dataSize units='bytes'>1</dataSize></dataset>\n"
            '    <dataset name="readme" urlPath="README.txt"/>\n'
            "  </dataset>\n</catalog>\n"
        )
        with http_file_server(www) as base:
            src = CatalogSource(f"{base}/catalog.xml")
            (found,) = src.listing()
            assert found.location == f"{dap}/wcofs.t03z.20241017.fields.n001.nc"
            w = Watcher(fresh_services.sessions, src, depths=[0.0], dt=3600.0, validity_s=0.0)
            (job,) = w.scan()
            assert job.payload["files"] == [found.location]
            assert w.scan() == []


def test_rebuild_cli_watches_an_s3_prefix_once_per_new_cycle(s3, tmp_path, monkeypatch, capsys):
    """``driftloc-service rebuild --watch s3://... --once``, run as a new command each time (the
    command's main in this process, settings read afresh from the environment: a separate
    process would add only its start-up; the service's CLI start-up itself is tested in
    test_service_cli.py)."""
    import json
    import os

    from service.cli.main import main
    from service.settings import get_settings

    _put(s3, ofs_key("wcofs", "20241017", 3, "n", 1), SAMPLE.read_bytes())
    for name in [k for k in os.environ if k.startswith("DRIFTLOC_")]:
        if name not in ("DRIFTLOC_S3_ENDPOINT_URL", "DRIFTLOC_CACHE_DIR"):
            monkeypatch.delenv(name)
    monkeypatch.setenv("DRIFTLOC_DATABASE_URL", f"sqlite:///{tmp_path / 'fleet.db'}")
    monkeypatch.setenv("DRIFTLOC_MODEL_DIR", str(tmp_path / "models"))
    monkeypatch.setenv("DRIFTLOC_BOOTSTRAP_SAMPLE", "false")
    monkeypatch.chdir(tmp_path)
    watch = [
        "rebuild", "--watch", "s3://noaa-nos-ofs-pds/wcofs/netcdf", "--lookback-days", "-1",
        "--match", "*.fields.*.nc", "--series", "--once", "--queue-only",
    ]  # fmt: skip

    def run(argv: list[str]) -> str:
        get_settings.cache_clear()  # each command reads the environment, as a new process would
        try:
            assert main(argv) == 0, capsys.readouterr().err
        finally:
            get_settings.cache_clear()
        return capsys.readouterr().out

    run(["migrate"])

    def look() -> list[int]:
        return json.loads(run(watch).strip().splitlines()[-1])["queued"]

    assert len(look()) == 1
    assert look() == [], "a restarted watcher remembers the cycle in the database"
    _put(s3, ofs_key("wcofs", "20241018", 3, "n", 1), _cycle(tmp_path / "c2.nc", 24))
    assert len(look()) == 1
