"""Model rebuilds from new ROMS forecasts: a second forecast dropped into a watched directory is
built (on Dask), activated, and a log stored ``unmatched`` gets its track; a failing build records
its error and the active model stays; a worker killed mid-job leaves a job another worker finishes
without redoing the finished part; the ``rebuild`` command. Each test owns a fresh database."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import pytest
import xarray as xr
from sqlalchemy import update

from driftloc.sample import SAMPLE_DT_S, sample_path
from service.api.app import create_app
from service.cli.main import main
from service.jobs.queue import get_job
from service.jobs.rebuild import KIND, DaskBuilder, InlineBuilder, RebuildJob, queue
from service.jobs.schemas import RebuildRequest
from service.jobs.watch import Watcher
from service.jobs.worker import Worker
from service.storage.keys import create_key
from service.storage.tables import Job, JobState, ModelRecord, ModelStatus
from service.storage.types import utcnow
from tests.romsfactory import roms_dataset

pytestmark = pytest.mark.anyio

TWO_DAYS_S = 2 * 86400
SAMPLE_START = datetime(2024, 10, 17, 6, 0, tzinfo=UTC)  # inside the sample model's window


def shifted_forecast(out: Path, seconds: float) -> Path:
    """The shipped sample with its ``ocean_time`` moved by ``seconds``, dropped into place
    atomically (written under a hidden name, then renamed)."""
    with xr.open_dataset(sample_path(), decode_times=False) as ds, xr.set_options(keep_attrs=True):
        moved = ds.load().assign_coords(ocean_time=ds["ocean_time"] + seconds)
    part = out.with_name(f".{out.name}.part")
    moved.to_netcdf(part)
    os.replace(part, out)
    return out


@pytest.fixture
async def http(fresh_services, asgi_client) -> AsyncIterator[httpx.AsyncClient]:
    """A client of an app on the fresh database, with an admin key of that database."""
    app = create_app(fresh_services.settings)
    with fresh_services.sessions() as s:
        admin = create_key(s, "admin").key
    async with asgi_client(app, admin) as c:
        yield c
    app.state.services.engine.dispose()


@pytest.fixture
def inline_worker(fresh_services) -> Worker:
    return Worker(fresh_services.sessions, {KIND: RebuildJob(fresh_services, InlineBuilder())})


@pytest.fixture
def dask_worker(fresh_services) -> Iterator[Worker]:
    builder = DaskBuilder(n_workers=1, processes=False)  # a LocalCluster in this process
    try:
        yield Worker(fresh_services.sessions, {KIND: RebuildJob(fresh_services, builder)})
    finally:
        builder.close()


def _watcher(services) -> Watcher:
    return Watcher(
        services.sessions, services.settings.forecast_dir, depths=[0.0], dt=SAMPLE_DT_S, validity_s=86400.0, settle_s=0
    )


def _job(services, job_id: int) -> Job:
    with services.sessions() as s:
        return get_job(s, job_id)


async def test_new_forecast_in_a_watched_directory_is_built_activated_and_matches_unmatched_logs(
    fresh_services, registered_sample, http, dask_worker, make_log
):
    later = make_log(110, steps=10, start_time=SAMPLE_START + timedelta(seconds=TWO_DAYS_S))
    r = await http.post("/drifters/d-later/logs", json=later.model_dump(mode="json"))
    assert r.status_code == 422 and r.json()["missing"] == ["date"]

    forecasts = fresh_services.settings.forecast_dir
    shutil.copy(sample_path(), forecasts / "wcofs-a.nc")
    watcher = _watcher(fresh_services)
    (first,) = watcher.scan()
    assert dask_worker.drain() == 1
    (built,) = _job(fresh_services, first.id).result["built"]
    assert built["superseded"] == [registered_sample.id]  # the same window rebuilt: replaces the sample
    assert built["reprocessed"]["done"] == 0  # the log's date is still not covered

    shifted_forecast(forecasts / "wcofs-b.nc", TWO_DAYS_S)  # the second forecast arrives
    (second,) = watcher.scan()
    assert watcher.scan() == []
    assert _watcher(fresh_services).scan() == []  # remembered in the database, not in the process
    assert dask_worker.drain() == 1

    job = (await http.get(f"/jobs/{second.id}")).json()
    assert (job["state"], job["progress"], job["attempts"], job["error"]) == ("done", 1.0, 1, None)
    (built,) = job["result"]["built"]
    assert built["superseded"] == [] and built["reprocessed"] == {"done": 1, "unmatched": 0, "failed": 0, "busy": 0}
    model = (await http.get(f"/models/{built['model_id']}")).json()
    assert model["status"] == "active" and model["valid_from"] == "2024-10-19T01:00:00Z"
    assert Path(model["artifact_path"]).parent.name == "wcofs-b-0m"  # a versioned directory

    stored = (await http.get(f"/drifters/d-later/logs/{later.log_id}")).json()
    assert stored["status"] == "done" and stored["model_id"] == built["model_id"]
    track = (await http.get("/drifters/d-later/track")).json()
    assert len(track["geometry"]["coordinates"]) == 11
    jobs = (await http.get("/jobs", params={"state": "done"})).json()["items"]
    assert [j["id"] for j in jobs] == [first.id, second.id]


def _truncated(out: Path) -> None:
    data = sample_path().read_bytes()
    out.write_bytes(data[: len(data) // 2])


def _roms(change: Callable[[xr.Dataset], xr.Dataset]) -> Callable[[Path], None]:
    """A small synthetic ROMS file, changed by ``change``."""
    return lambda out: change(roms_dataset()).to_netcdf(out)


#: broken forecasts: (writer, depth built, words of the job's error)
BAD_FORECASTS = {
    "truncated": (_truncated, 0, "not a readable NetCDF file"),
    "missing-u": (_roms(lambda ds: ds.drop_vars("u")), 0, "no velocity variables found"),
    "missing-v": (_roms(lambda ds: ds.drop_vars("v")), 0, "no velocity variables found"),
    "missing-mask": (_roms(lambda ds: ds.drop_vars("mask_rho")), 0, "missing 'mask_rho'"),
    "wrong-dims": (
        _roms(lambda ds: ds.assign(u=(("ocean_time", "s_rho", "xi_u", "eta_u"), ds["u"].values.transpose(0, 1, 3, 2)))),
        0,
        "'u' has horizontal dims ('xi_u', 'eta_u')",
    ),
    "all-land": (_roms(lambda ds: ds.assign(mask_rho=ds["mask_rho"] * 0)), 0, "every cell as land"),
    "land-at-depth": (_roms(lambda ds: ds.assign(h=ds["h"] * 0 + 5.0)), 50, "no water at depth 50.0 m"),
}


@pytest.mark.parametrize("name", list(BAD_FORECASTS))
async def test_a_failing_build_records_its_error_and_the_active_model_stays(
    fresh_services, registered_sample, http, inline_worker, make_log, name
):
    write, depth, words = BAD_FORECASTS[name]
    write(fresh_services.settings.forecast_dir / f"{name}.nc")
    before = (await http.get("/models")).json()["items"]
    r = await http.post("/models/rebuild", json={"roms": f"{name}.nc", "depths": [depth]})
    assert r.status_code == 202, r.text
    assert r.headers["Location"] == r.json()["url"] and r.json()["state"] == "queued"
    assert inline_worker.drain() == 1

    job = (await http.get(r.headers["Location"])).json()
    assert (job["state"], job["attempts"]) == ("failed", 1)  # bad input: not retried
    assert f"{name}.nc" in job["error"] and words in job["error"], job["error"]
    assert job["result"]["built"] == [] and len(job["result"]["failed"]) == 1
    assert not (fresh_services.registry.model_dir / f"{name}-{depth}m").exists()
    assert (await http.get("/models")).json()["items"] == before  # nothing registered, nothing retired

    assert (await http.get(f"/models/{registered_sample.id}")).json()["status"] == "active"
    log = make_log(111, steps=6)
    r = await http.post("/drifters/d-now/logs", json=log.model_dump(mode="json"))
    assert r.status_code == 201 and r.json()["model_id"] == registered_sample.id


async def test_rebuild_requests_outside_the_forecast_directory_are_refused(http, tmp_path):
    for roms, words in (
        ("/etc", "not inside"),
        ("../", "not inside"),
        ("missing.nc", "no such file"),
        (".", "no forecast files"),
        ("~no-such-user-here/f.nc", "cannot expand"),
    ):
        r = await http.post("/models/rebuild", json={"roms": roms})
        assert r.status_code == 422 and words in r.json()["detail"], (roms, r.text)


def test_a_worker_killed_mid_job_leaves_a_job_another_worker_finishes(fresh_services, inline_worker):
    settings = fresh_services.settings
    for i in range(4):
        shutil.copy(sample_path(), settings.forecast_dir / f"wcofs-{i}.nc")
    with fresh_services.sessions() as s:
        job_id = queue(s, settings, RebuildRequest(roms=".")).id
    env = {k: v for k, v in os.environ.items() if not k.startswith("DRIFTLOC_")}
    env.update(
        DRIFTLOC_DATABASE_URL=settings.database_url,
        DRIFTLOC_MODEL_DIR=str(settings.model_dir),
        DRIFTLOC_BOOTSTRAP_SAMPLE="false",
        DRIFTLOC_DASK_SCHEDULER="inline",
        DRIFTLOC_JOB_POLL_S="0.1",
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "worker"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        # a generous start-up: a fresh interpreter importing the service and the science core
        # took over 60 s on the 2-core CI machine with the whole suite running beside it
        deadline = time.monotonic() + 240
        while not (_job(fresh_services, job_id).result or {}).get("built"):  # the first model is in
            assert proc.poll() is None and time.monotonic() < deadline, "the worker did not start the job"
            time.sleep(0.02)
    finally:
        proc.kill()
        proc.wait()
    job = _job(fresh_services, job_id)
    assert job.state == JobState.running and 0 < job.progress < 1, "killed too late to be mid-job"
    done_before = {b["model_id"] for b in job.result["built"]}

    with fresh_services.sessions() as s:  # an hour later: the dead worker's lease has expired
        s.execute(update(Job).where(Job.id == job_id).values(heartbeat_at=utcnow() - timedelta(hours=1)))
        s.commit()
    assert inline_worker.run_one() == job_id
    job = _job(fresh_services, job_id)
    assert (job.state, job.attempts, job.progress) == (JobState.done, 2, 1.0)
    built = job.result["built"]
    assert sorted(Path(b["roms"]).name for b in built) == [f"wcofs-{i}.nc" for i in range(4)]
    assert done_before <= {b["model_id"] for b in built}  # the dead worker's models were kept
    with fresh_services.sessions() as s:
        active = s.query(ModelRecord).filter(ModelRecord.status == ModelStatus.active).all()
    assert len(active) == 1  # each build superseded the one before (same region and window)


def test_rebuild_command(fresh_services, monkeypatch, capsys):
    from service.settings import get_settings

    settings = fresh_services.settings
    for key, value in {
        "DATABASE_URL": settings.database_url,
        "MODEL_DIR": str(settings.model_dir),
        "BOOTSTRAP_SAMPLE": "false",
    }.items():
        monkeypatch.setenv(f"DRIFTLOC_{key}", value)
    get_settings.cache_clear()
    try:
        forecasts = settings.forecast_dir
        shutil.copy(sample_path(), forecasts / "wcofs-a.nc")
        once = [
            "rebuild",
            "--roms",
            str(forecasts / "wcofs-a.nc"),
            *"--depths 0 --dt 43200 --dask-scheduler threads".split(),
        ]
        assert main(once) == 0
        assert '"state": "done"' in capsys.readouterr().out
        shifted_forecast(forecasts / "wcofs-b.nc", TWO_DAYS_S)
        watch = ["rebuild", "--watch", str(forecasts), *"--every 1h --once --settle 0 --dask-scheduler inline".split()]
        assert main(watch) == 0  # both files are new to the watcher (the first was a one-off rebuild)
        assert capsys.readouterr().out.strip() == '{"queued": [2, 3]}'
        assert main(watch) == 0
        assert capsys.readouterr().out.strip() == '{"queued": []}'
        assert main(["rebuild", "--roms", str(forecasts / "nope.nc")]) == 1
    finally:
        get_settings.cache_clear()
    with fresh_services.sessions() as s:
        assert [get_job(s, i).state for i in (1, 2, 3)] == ["done", "done", "done"]


def test_two_watchers_queue_each_new_file_once(fresh_services):
    import threading

    forecasts = fresh_services.settings.forecast_dir
    for i in range(3):
        shutil.copy(sample_path(), forecasts / f"wcofs-{i}.nc")
    watchers = [_watcher(fresh_services) for _ in range(2)]
    queued: list[list[Job]] = [[], []]
    threads = [threading.Thread(target=lambda i=i: queued[i].extend(watchers[i].scan())) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    files = sorted(Path(j.payload["files"][0]).name for j in queued[0] + queued[1])
    assert files == ["wcofs-0.nc", "wcofs-1.nc", "wcofs-2.nc"]
