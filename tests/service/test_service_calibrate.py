"""Learning from the fleet: the ``calibrate`` job fits r and q of a registered model to the logs
with surfacing fixes the service stored for it (the same function as ``driftloc calibrate``),
registers the fit as a new active version and reports the gain on the held-back logs; queued by
``POST /models/{model_id}/calibrate`` (admin) or ``driftloc-service calibrate``. Each test owns a
fresh database (SQLite, or PostgreSQL with ``DRIFTLOC_TEST_DATABASE_URL``)."""

from __future__ import annotations

import shutil
from collections.abc import AsyncIterator

import httpx
import numpy as np
import pytest

from driftloc.calibration import calibrate_model
from driftloc.hmm import Emission
from driftloc.log import CompassLog
from driftloc.model import load_model
from driftloc.sample import sample_path
from driftloc.simulate import simulate_chain
from service.api.app import create_app
from service.cli.main import main
from service.jobs import calibrate
from service.jobs.queue import QueueOptions, get_job
from service.jobs.worker import Worker
from service.storage.keys import create_key
from service.storage.tables import ModelRecord, ModelStatus
from tests.service.conftest import SAMPLE_START

pytestmark = pytest.mark.anyio

GRID = {"r_values": [0.5, 0.8], "q_values": [0.6, 0.8], "holdout": 0.25}


@pytest.fixture
def sample_record(registered_sample, fresh_services) -> ModelRecord:
    """The sample's model registered in the fresh database (the service conftest's), its ROMS
    source in the forecast directory (where a calibration looks for it)."""
    shutil.copy(sample_path(), fresh_services.settings.forecast_dir / sample_path().name)
    return registered_sample


@pytest.fixture
async def http(fresh_services, asgi_client) -> AsyncIterator[tuple[httpx.AsyncClient, str]]:
    """A client of an app on the fresh database with an admin key, and an operator key."""
    app = create_app(fresh_services.settings)
    with fresh_services.sessions() as s:
        admin, operator = create_key(s, "admin").key, create_key(s, "operator").key
    async with asgi_client(app, admin) as c:
        yield c, operator
    app.state.services.engine.dispose()


def fleet_logs(model, n: int, steps: int = 12, seed: int = 0, q: float = 0.6) -> list[CompassLog]:
    """``n`` sector logs with surfacing fixes simulated on the model's own chain (r = 0.8) read by
    a compass worse than the model assumes (``q`` = 0.6, the model 0.8), each from a start that
    stays in the domain."""
    rng = np.random.default_rng(seed)
    out: list[CompassLog] = []
    while len(out) < n:
        try:
            start = int(rng.integers(model.chain.n))
            sim = simulate_chain(model.chain, start, steps, rng, emission=Emission(q=q), start_time=SAMPLE_START)
        except ValueError:  # left the domain
            continue
        out.append(sim.to_log(f"fleet-{len(out)}", end=True))
    return out


async def _upload(client: httpx.AsyncClient, logs: list[CompassLog]) -> None:
    for k, lg in enumerate(logs):
        r = await client.post(f"/drifters/d-{k}/logs", json=lg.model_dump(mode="json"))
        assert r.status_code == 201, r.text


async def test_a_calibration_job_registers_the_fit_and_reports_the_held_back_gain(fresh_services, sample_record, http):
    client, operator = http
    model = load_model(sample_record.artifact_path)
    logs = fleet_logs(model, 8)
    await _upload(client, logs)
    no_fix = fleet_logs(model, 1, seed=9)[0].model_copy(update={"end": None, "log_id": "no-fix"})
    await _upload(client, [no_fix])  # stored and localized, but it cannot calibrate

    r = await client.post(
        f"/models/{sample_record.id}/calibrate", json=GRID, headers={"Authorization": f"Bearer {operator}"}
    )
    assert r.status_code == 403
    r = await client.post(f"/models/{sample_record.id}/calibrate", json=GRID)
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["kind"] == "calibrate" and job["state"] == "queued" and r.headers["location"] == job["url"]

    worker = Worker(fresh_services.sessions, {calibrate.KIND: calibrate.CalibrateJob(fresh_services)})
    assert worker.drain() == 1
    done = (await client.get(job["url"])).json()
    assert done["state"] == "done", done["error"]
    res = done["result"]
    assert res["from_model"] == sample_record.id and res["superseded"] == [sample_record.id]
    assert res["logs"] == {"used": 8, "fitted": 6, "held_back": 2, "skipped": {"no surfacing fix": 1}}

    # the same numbers as the function behind `driftloc calibrate`, on the logs as stored
    want = calibrate_model(
        model, str(sample_path()), logs, **{k: tuple(v) if isinstance(v, list) else v for k, v in GRID.items()}
    )
    fit = want.fit
    assert res["r"] == {"before": 0.8, "after": fit.best_r} and res["q"] == {"before": 0.8, "after": fit.best_q}
    ll = res["held_back_loglik_per_log"]
    assert ll["before"] == pytest.approx(fit.held_loglik_before) and ll["after"] == pytest.approx(fit.held_loglik_after)
    assert ll["gain"] == pytest.approx(fit.held_loglik_after - fit.held_loglik_before)
    km = res["held_back_final_km_without_end_fix"]
    assert km["after"] == pytest.approx(fit.held_final_km_after)
    assert km["gain"] == pytest.approx(fit.held_final_km_after - fit.held_final_km_before)
    # logs made with the model's r and a worse compass: the fit finds q = 0.6, and the held-back
    # logs are more likely under it
    assert (fit.best_r, fit.best_q) == (0.8, 0.6) and ll["gain"] > 0

    # the new version is registered, active in place of the old one, and localizes with its q
    models = {m["id"]: m for m in (await client.get("/models")).json()["items"]}
    assert models[res["model_id"]]["status"] == "active" and models[sample_record.id]["status"] == "inactive"
    with fresh_services.sessions() as s:
        new = fresh_services.registry.get(s, res["model_id"])
        loaded = fresh_services.registry.load(new)
    assert loaded.model.meta.compass_q == fit.best_q and loaded.hmm.emission.q == fit.best_q
    assert loaded.model.meta.calibration["from_model"]["model_id"] == sample_record.id
    assert loaded.model.chain.r == fit.best_r
    # /jobs lists it by kind
    listed = (await client.get("/jobs", params={"kind": "calibrate"})).json()["items"]
    assert [j["id"] for j in listed] == [job["id"]]


async def test_a_calibration_retried_after_it_registered_registers_no_other_version(
    fresh_services, sample_record, http, monkeypatch
):
    """The worker dies after the job registered its version (here: the first attempt raises
    once its version is active): the retry of the same job answers with that same version, and
    does not calibrate again."""
    client, _ = http
    await _upload(client, fleet_logs(load_model(sample_record.artifact_path), 6, seed=3))
    job = (await client.post(f"/models/{sample_record.id}/calibrate", json=GRID)).json()
    handler = calibrate.CalibrateJob(fresh_services)

    def dies_after_registering(ctx):
        handler(ctx)
        raise RuntimeError("the worker died after registering")

    options = QueueOptions(retry_delay_s=0.0)
    assert Worker(fresh_services.sessions, {calibrate.KIND: dies_after_registering}, options=options).run_one() == job["id"]
    with fresh_services.sessions() as s:
        first = [m.id for m in fresh_services.registry.active(s) if m.id != sample_record.id]
        assert len(first) == 1 and get_job(s, job["id"]).state == "queued"  # to be retried

    def no_second_fit(*args, **kwargs):
        raise AssertionError("the retry calibrated again")

    monkeypatch.setattr("driftloc.evaluation.calibrate_cli.calibrate_model", no_second_fit)
    assert Worker(fresh_services.sessions, {calibrate.KIND: handler}, options=options).drain() == 1
    done = (await client.get(job["url"])).json()
    assert done["state"] == "done" and done["attempts"] == 2, done
    assert done["result"]["model_id"] == first[0]  # the same job, the same version
    assert done["result"]["superseded"] == [sample_record.id]
    assert done["result"]["logs"]["used"] == 6
    with fresh_services.sessions() as s:
        assert len(fresh_services.registry.list_page(s, limit=100, cursor=None)[0]) == 2  # the sample and one fit


async def test_calibration_refusals_are_problem_details_or_a_failed_job(fresh_services, sample_record, http):
    client, _ = http
    r = await client.post("/models/no-such-model/calibrate", json={})
    assert r.status_code == 404 and r.headers["content-type"].startswith("application/problem+json")
    assert r.json()["type"] == "urn:driftloc:problem:model-not-found"
    for body in ({"holdout": 1.5}, {"r_values": []}, {"q_values": [1.2]}, {"grid": 3}):
        r = await client.post(f"/models/{sample_record.id}/calibrate", json=body)
        assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json"), body
    # no stored logs: the job fails at once, saying why
    r = await client.post(f"/models/{sample_record.id}/calibrate")
    assert r.status_code == 202
    worker = Worker(fresh_services.sessions, {calibrate.KIND: calibrate.CalibrateJob(fresh_services)})
    assert worker.drain() == 1
    with fresh_services.sessions() as s:
        job = get_job(s, r.json()["id"])
        assert job.state == "failed" and job.attempts == 1
        assert "0 stored log(s) with a surfacing fix" in job.error and "need at least 2" in job.error
    # logs, but a grid the fit refuses (q = 1 leaves no mass for the other sectors): failed at once
    await _upload(client, fleet_logs(load_model(sample_record.artifact_path), 2, seed=5))
    r = await client.post(f"/models/{sample_record.id}/calibrate", json={"r_values": [0.8], "q_values": [1.0]})
    assert worker.drain() == 1
    with fresh_services.sessions() as s:
        job = get_job(s, r.json()["id"])
        assert job.state == "failed" and job.attempts == 1 and "exceeds 1" in job.error, job.error
    # a forecast file of the model's name that is not its source: refused, not read
    (fresh_services.settings.forecast_dir / sample_path().name).write_bytes(b"another file")
    r = await client.post(f"/models/{sample_record.id}/calibrate", json=GRID)
    assert worker.drain() == 1
    with fresh_services.sessions() as s:
        job = get_job(s, r.json()["id"])
        assert job.state == "failed" and "is not the ROMS source model" in job.error, job.error
        active = s.query(ModelRecord).filter(ModelRecord.status == ModelStatus.active).all()
    assert [m.id for m in active] == [sample_record.id]


async def test_calibrate_command(fresh_services, sample_record, http, monkeypatch, capsys):
    from service.settings import get_settings

    client, _ = http
    model = load_model(sample_record.artifact_path)
    await _upload(client, fleet_logs(model, 4, seed=2))
    settings = fresh_services.settings
    for key, value in {
        "DATABASE_URL": settings.database_url,
        "MODEL_DIR": str(settings.model_dir),
        "FORECAST_DIR": str(settings.forecast_dir),
        "BOOTSTRAP_SAMPLE": "false",
    }.items():
        monkeypatch.setenv(f"DRIFTLOC_{key}", value)
    get_settings.cache_clear()
    try:
        assert main(["calibrate", "--model", sample_record.id, "--r", "0.5,0.8", "--q", "0.8", "--holdout", "0.5"]) == 0
        out = capsys.readouterr().out
        assert '"state": "done"' in out and '"held_back": 2' in out
        assert main(["calibrate", "--model", sample_record.id, "--r", "0.8", "--q", "1.0"]) == 1  # a fit refused
        assert '"state": "failed"' in capsys.readouterr().out
        assert main(["calibrate", "--model", "nope"]) == 1
        assert "no model with id 'nope'" in capsys.readouterr().err
        assert main(["calibrate", "--model", sample_record.id, "--q", "1.5"]) == 2
        assert "--q: Input should be less than or equal to 1" in capsys.readouterr().err
    finally:
        get_settings.cache_clear()
