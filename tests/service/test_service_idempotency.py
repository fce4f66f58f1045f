"""Uploading the same log twice, concurrently, or with other content under the same id."""

from __future__ import annotations

import time

import anyio
import pytest
from sqlalchemy import func, select, update

from service.storage.tables import Log, TrackRecord

pytestmark = pytest.mark.anyio


def stored(app, drifter_id: str) -> tuple[int, int]:
    """(logs, track points) stored for a drifter."""
    with app.state.services.sessions() as s:
        logs = s.scalar(select(func.count()).select_from(Log).where(Log.drifter_id == drifter_id))
        points = s.scalar(
            select(func.coalesce(func.sum(TrackRecord.n_points), 0)).join(Log, Log.id == TrackRecord.log_pk)
            .where(Log.drifter_id == drifter_id)
        )
    return logs, points


async def test_same_log_again_returns_the_stored_result(app, client, drifter_id, make_log):
    log = make_log(20, steps=30)
    url = f"/drifters/{drifter_id}/logs"
    first = await client.post(url, json=log.model_dump(mode="json"))
    assert first.status_code == 201
    assert "idempotent-replayed" not in first.headers
    again = await client.post(url, json=log.model_dump(mode="json"))
    assert again.status_code == 201
    assert again.headers["idempotent-replayed"] == "true"
    assert again.json() == first.json()
    assert stored(app, drifter_id) == (1, 31)


async def test_same_log_id_with_other_content_is_a_conflict(app, client, drifter_id, make_log):
    log = make_log(21, steps=30)
    url = f"/drifters/{drifter_id}/logs"
    assert (await client.post(url, json=log.model_dump(mode="json"))).status_code == 201
    changed = log.model_dump(mode="json")
    changed["compass"] = changed["compass"][:-1]
    r = await client.post(url, json=changed)
    assert r.status_code == 409
    assert r.headers["content-type"] == "application/problem+json"
    problem = r.json()
    assert problem["type"].endswith("log-conflict") and problem["status"] == 409
    assert problem["log_url"] == f"{url}/{log.log_id}"
    assert stored(app, drifter_id) == (1, 31)


async def test_same_log_under_another_drifter_is_another_log(app, client, drifter_id, make_log):
    log = make_log(22, steps=10)
    for d in (drifter_id, drifter_id + "-b"):
        assert (await client.post(f"/drifters/{d}/logs", json=log.model_dump(mode="json"))).status_code == 201
    assert stored(app, drifter_id) == (1, 11)
    assert stored(app, drifter_id + "-b") == (1, 11)


async def test_concurrent_duplicates_are_stored_once(app, client, drifter_id, make_log):
    log = make_log(23, steps=100)
    url = f"/drifters/{drifter_id}/logs"
    responses = []

    async def post() -> None:
        responses.append(await client.post(url, json=log.model_dump(mode="json")))

    async with anyio.create_task_group() as tg:
        for _ in range(8):
            tg.start_soon(post)
    assert [r.status_code for r in responses] == [201] * 8, [r.text for r in responses]
    assert len({r.text for r in responses}) == 1
    assert sum("idempotent-replayed" not in r.headers for r in responses) == 1
    assert stored(app, drifter_id) == (1, 101)


async def test_concurrent_distinct_logs_are_all_stored(app, client, drifter_id, make_log):
    logs = [make_log(30 + k, steps=50) for k in range(6)]
    results = {}

    async def post(log) -> None:
        r = await client.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
        results[log.log_id] = r.status_code

    async with anyio.create_task_group() as tg:
        for log in logs:
            tg.start_soon(post, log)
    assert set(results.values()) == {201}
    assert stored(app, drifter_id) == (6, 6 * 51)
    last = max(logs, key=lambda g: g.start_time)
    r = await client.get(f"/drifters/{drifter_id}")
    assert r.json()["last_log_id"] in {g.log_id for g in logs if g.start_time == last.start_time}


def _stuck(app, drifter_id: str, log, lease_s: float) -> None:
    """A log stored as received by a request that then vanished (its lease runs lease_s)."""
    from service.ingest.parse import content_hash
    from service.ingest.pipeline import _store_received

    services = app.state.services
    with services.sessions() as s:
        assert _store_received(s, services.registry, drifter_id, log, None, content_hash(log), "dead", lease_s)


async def test_log_abandoned_by_a_dead_request_is_taken_over(app, client, drifter_id, make_log):
    log = make_log(40, steps=10)
    _stuck(app, drifter_id, log, lease_s=-1.0)  # lease already expired
    r = await client.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
    assert r.status_code == 201, r.text
    assert r.json()["status"] == "done"
    assert stored(app, drifter_id) == (1, 11)


def test_log_held_by_a_live_request_is_in_progress_at_once_in_the_pipeline(app, drifter_id, make_log):
    """The pipeline looks once and answers: the waiting is the gateways' (one wait, on the event
    loop: :meth:`Services.upload_async`)."""
    from service.errors import LogInProgress
    from service.ingest.pipeline import ingest_log

    log = make_log(41, steps=10)
    _stuck(app, drifter_id, log, lease_s=60.0)
    services = app.state.services
    t0 = time.monotonic()
    with services.sessions() as s, pytest.raises(LogInProgress) as info:
        ingest_log(s, services.registry, drifter_id, log)
    assert time.monotonic() - t0 < 2.0  # not services.settings.inflight_wait_s (10 s)
    assert info.value.headers["Retry-After"] == "1"
    assert stored(app, drifter_id) == (1, 0)


@pytest.mark.parametrize("wait_s", [0.3, 1.0])
async def test_upload_of_a_log_held_by_a_live_request_waits_then_409(
    own_app, api_keys, drifter_id, make_log, monkeypatch, wait_s
):
    import httpx

    app = own_app(inflight_wait_s=wait_s)
    log = make_log(42 + int(10 * wait_s), steps=10)
    _stuck(app, drifter_id, log, lease_s=60.0)
    looks = []
    real = type(app.state.services).upload

    def counting(self, *args, **kwargs):
        looks.append(time.monotonic())
        return real(self, *args, **kwargs)

    monkeypatch.setattr(type(app.state.services), "upload", counting)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t",
                                 headers={"Authorization": f"Bearer {api_keys['admin']}"}) as c:
        t0 = time.monotonic()
        r = await c.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
        waited = time.monotonic() - t0
    assert r.status_code == 409, r.text
    assert r.json()["type"].endswith("log-in-progress") and r.headers["Retry-After"] == "1"
    assert wait_s * 0.7 <= waited < wait_s + 5.0
    assert len(looks) >= 3  # it looked again, with pauses in between (not once, not busily)
    assert len(looks) <= 2 + wait_s / 0.01
    assert stored(app, drifter_id) == (1, 0)


def test_result_of_a_request_whose_lease_was_taken_over_is_not_stored(app, drifter_id, make_log, monkeypatch):
    """The lease runs out while the log is localized and another request takes the log over:
    the late result is refused (409, retry), and none of it is written: no track point, no
    region, the drifter's last position unchanged (on PostgreSQL all of it is one statement
    guarded by the lease)."""
    import service.ingest.pipeline as ingest
    from service.access import Principal
    from service.errors import LogInProgress
    from service.storage.tables import Drifter, KeyRole, Region

    services = app.state.services
    log = make_log(43, steps=10)
    real = ingest.localize

    def taken_over_meanwhile(*args, **kwargs):
        with services.sessions() as s:
            s.execute(update(Log).where(Log.drifter_id == drifter_id, Log.log_id == log.log_id)
                      .values(lease_token="another-request"))
            s.commit()
        return real(*args, **kwargs)

    monkeypatch.setattr(ingest, "localize", taken_over_meanwhile)
    with pytest.raises(LogInProgress, match="taken over"):
        services.upload(drifter_id, log.model_dump_json().encode(), principal=Principal("test", KeyRole.admin))
    assert stored(app, drifter_id) == (1, 0)
    with services.sessions() as s:
        row = s.scalars(select(Log).where(Log.drifter_id == drifter_id)).one()
        assert (row.status, row.lease_token) == ("received", "another-request")
        assert s.scalar(select(func.count()).select_from(Region).where(Region.log_pk == row.id)) == 0
        assert s.get(Drifter, drifter_id).last_log_id is None
