"""Failed logs are not lost either (issue 17): a log stored ``failed`` (its processing crashed past
the attempt bound, it was over the work budget, the model rejected it) is listed for operators
(``GET /failed-logs``) and reprocessed after a fix (``POST /drifters/{id}/logs/{log_id}/reprocess``,
an operator or admin key) through the same ``reingest`` as a rejected upload, its attempts counted
afresh; errors are problem details."""

from __future__ import annotations

import httpx
import pytest

import service.ingest.pipeline as pipeline
from tests.service.test_service_bad_input import assert_problem

pytestmark = pytest.mark.anyio


def _client(app, key: str) -> httpx.AsyncClient:
    transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
    return httpx.AsyncClient(transport=transport, base_url="http://t", headers={"Authorization": f"Bearer {key}"})


async def _failed(client, auth, drifter_id) -> list[dict]:
    r = await client.get("/failed-logs", params={"drifter_id": drifter_id}, headers=auth("operator"))
    assert r.status_code == 200, r.text
    return r.json()["items"]


def _crash_log(monkeypatch, log_id: str) -> list[int]:
    """Make localizing ``log_id`` raise (a bug); the calls made."""
    calls: list[int] = []
    real = pipeline.localize

    def crashing(hmm, compass_log, *args, **kw):
        if compass_log.log_id == log_id:
            calls.append(1)
            raise RuntimeError("a bug in the localization")
        return real(hmm, compass_log, *args, **kw)

    monkeypatch.setattr(pipeline, "localize", crashing)
    return calls


async def test_a_log_failed_past_its_attempts_is_listed_and_reprocessed_after_the_fix(
    own_app, api_keys, auth, drifter_id, make_log, monkeypatch
):
    app = own_app(max_log_attempts=1)
    doc = make_log(320, steps=6, log_id="crashes").model_dump(mode="json")
    url = f"/drifters/{drifter_id}/logs/crashes"
    calls = _crash_log(monkeypatch, "crashes")
    async with _client(app, api_keys["admin"]) as admin, _client(app, api_keys["operator"]) as ops:
        assert (await admin.post(f"/drifters/{drifter_id}/logs", json=doc)).status_code == 500
        gave_up = await admin.post(f"/drifters/{drifter_id}/logs", json=doc)
        assert_problem(gave_up, 422, "processing-failed", "failed 1 times")
        assert len(calls) == 1

        (item,) = await _failed(ops, auth, drifter_id)
        assert item["url"] == url and item["status"] == "failed" and item["attempts"] == 1
        assert item["problem"]["type"] == "urn:driftloc:problem:processing-failed"
        # a drifter may neither list nor reprocess, its own log included
        drifter = auth("drifter", drifter_id)
        assert_problem(await ops.get("/failed-logs", headers=drifter), 403, "forbidden")
        assert_problem(await ops.post(f"{url}/reprocess", headers=drifter), 403, "forbidden")

        # still broken: reprocessing tries once more (attempts counted afresh) and fails again
        assert (await ops.post(f"{url}/reprocess")).status_code == 500
        assert len(calls) == 2
        assert_problem(await ops.post(f"{url}/reprocess"), 409, "log-not-failed", "received")
        assert_problem(await admin.post(f"/drifters/{drifter_id}/logs", json=doc), 422, "processing-failed")
        assert len(calls) == 2  # the attempt bound holds again after a reprocessing

        monkeypatch.undo()  # the fix
        done = await ops.post(f"{url}/reprocess")
        assert done.status_code == 201, done.text
        assert done.headers["location"] == url
        out = done.json()
        assert out["status"] == "done" and out["problem"] is None and out["attempts"] == 1
        assert out["track_url"] == f"{url}/track"
        assert (await ops.get(out["track_url"])).json()["properties"]["log_ids"][0] == "crashes"
        assert await _failed(ops, auth, drifter_id) == []
        # done now: the drifter's own re-upload replays it; reprocessing it again is refused
        replay = await admin.post(f"/drifters/{drifter_id}/logs", json=doc)
        assert replay.status_code == 201 and replay.headers["idempotent-replayed"] == "true"
        assert_problem(await ops.post(f"{url}/reprocess"), 409, "log-not-failed", "done")


async def test_a_log_over_the_work_budget_is_reprocessed_once_the_budget_is_raised(
    own_app, api_keys, auth, drifter_id, make_log, sample_model
):
    steps = 20
    tight = own_app(max_work_cell_steps=sample_model.chain.n * (steps + 1) - 1)
    doc = make_log(321, steps=steps).model_dump(mode="json")
    url = f"/drifters/{drifter_id}/logs/{doc['log_id']}"
    async with _client(tight, api_keys["operator"]) as ops, _client(tight, api_keys["admin"]) as admin:
        assert_problem(await admin.post(f"/drifters/{drifter_id}/logs", json=doc), 422, "work-over-budget")
        # the same settings refuse it again, and it stays failed with its problem
        again = await ops.post(f"{url}/reprocess")
        assert_problem(again, 422, "work-over-budget")
        assert again.json()["log_url"] == url
        (item,) = await _failed(ops, auth, drifter_id)
        assert item["problem"]["type"].endswith("work-over-budget")
    async with _client(own_app(), api_keys["operator"]) as ops:
        done = await ops.post(f"{url}/reprocess")
        assert done.status_code == 201 and done.json()["status"] == "done", done.text
        assert await _failed(ops, auth, drifter_id) == []


async def test_failed_and_rejected_logs_are_reprocessed_by_one_function(
    client, auth, drifter_id, make_log, monkeypatch
):
    calls: list[str] = []
    real = pipeline.reingest
    monkeypatch.setattr(pipeline, "reingest", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    bad = {**make_log(322, steps=6).model_dump(mode="json"), "depth_m": -5}
    refused = await client.post(f"/drifters/{drifter_id}/logs", json=bad)
    assert refused.status_code == 422
    await client.post(f"{refused.json()['rejected_url']}/reprocess")
    land = make_log(323, steps=6, interval_s=60.0).model_dump(mode="json")  # not the model's step
    assert_problem(await client.post(f"/drifters/{drifter_id}/logs", json=land), 422, "log-rejected")
    assert_problem(await client.post(f"/drifters/{drifter_id}/logs/{land['log_id']}/reprocess"), 422, "log-rejected")
    assert calls == [drifter_id, drifter_id]


async def test_reprocessing_an_unknown_log_or_drifter_is_a_404_problem(client, drifter_id, make_log):
    assert_problem(await client.post(f"/drifters/{drifter_id}/logs/nothing/reprocess"), 404, "drifter-not-found")
    doc = make_log(324, steps=6).model_dump(mode="json")
    assert (await client.post(f"/drifters/{drifter_id}/logs", json=doc)).status_code == 201
    assert_problem(await client.post(f"/drifters/{drifter_id}/logs/nothing/reprocess"), 404, "log-not-found")
    assert_problem(await client.get("/failed-logs", params={"limit": 0}), 422, "validation-error")
