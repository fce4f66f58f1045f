"""``GET /drifters/{id}/prediction`` from the drifter's latest fix (the fields of ``driftloc
predict``, cached per drifter and model version, 422 for a time before the fix or past what the
policy allows), ``PATCH /drifters/{id}`` (the expected surfacing interval) and the ``overdue``
event: raised once per overdue spell with the prediction for its time, delivered to a real local
webhook receiver and the real Mosquitto broker."""

from __future__ import annotations

import json
import time
import uuid
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from sqlalchemy import select

from service.forwarding.config import destinations
from service.forwarding.overdue import queue_overdue
from service.settings import WebhookConfig
from service.storage.tables import Delivery, Drifter
from tests.service.test_service_forwarding import (  # noqa: F401 - receiver is a fixture
    MQTT_HOST,
    MQTT_PORT,
    _broker_up,
    _drain,
    _forwarder,
    _upload,
    mqtt_subscription,
    receiver,
)

pytestmark = pytest.mark.anyio

PROBLEM = "application/problem+json"


def _iso(t: datetime) -> str:
    return t.isoformat().replace("+00:00", "Z")


def _fix_time(summary: dict[str, Any]) -> datetime:
    return datetime.fromisoformat(summary["last"]["time"].replace("Z", "+00:00"))


async def test_prediction_from_the_latest_fix_and_its_cache(app, client, auth, drifter_id, make_log, monkeypatch):
    summary = await _upload(client, drifter_id, make_log(901, steps=4))
    fix = _fix_time(summary)
    at = [_iso(fix + timedelta(hours=12)), _iso(fix + timedelta(days=3))]
    r = await client.get(f"/drifters/{drifter_id}/prediction", params={"at": at}, headers=auth("operator"))
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["drifter_id"] == drifter_id and doc["log_id"] == summary["log_id"]
    assert doc["start"]["lat"] == pytest.approx(summary["last"]["lat"]) and doc["start"]["kind"] == "fix"
    first, later = doc["predictions"]
    assert [p["time"] for p in doc["predictions"]] == at
    for p in doc["predictions"]:
        levels = {g["level"]: g for g in p["regions"]}
        assert set(levels) == {0.5, 0.9}
        assert levels[0.5]["area_km2"] <= levels[0.9]["area_km2"]
        assert levels[0.9]["polygon"]["type"] == "MultiPolygon" and levels[0.9]["polygon"]["coordinates"]
        assert 0.0 <= p["outside_probability"] <= 1.0
    assert later["regions"][1]["area_km2"] > first["regions"][1]["area_km2"]  # the cloud spreads
    assert doc["model"]["checksum"] and doc["members"] == 1

    def broken(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the second request must come from the cache")

    monkeypatch.setattr("driftloc.predict.predict_model", broken)
    again = await client.get(f"/drifters/{drifter_id}/prediction", params={"at": at}, headers=auth("operator"))
    assert again.status_code == 200 and again.json() == doc
    other = await client.get(f"/drifters/{drifter_id}/prediction", params={"at": at[:1]}, headers=auth("operator"))
    assert other.status_code == 500  # another question is computed, not served from the cache


async def test_prediction_times_out_of_range_are_422_problems(client, auth, drifter_id, make_log, own_app):
    summary = await _upload(client, drifter_id, make_log(902, steps=2))
    fix = _fix_time(summary)
    url = f"/drifters/{drifter_id}/prediction"
    before = await client.get(url, params={"at": _iso(fix - timedelta(hours=1))}, headers=auth("operator"))
    assert before.status_code == 422 and before.headers["content-type"].startswith(PROBLEM)
    assert before.json()["type"].endswith("prediction-time") and "before the drifter's last fix" in before.json()["detail"]
    far = await client.get(url, params={"at": _iso(fix + timedelta(days=40))}, headers=auth("operator"))
    assert far.status_code == 422 and "30 days" in far.json()["detail"]
    bad = await client.get(url, params={"at": "tomorrow"}, headers=auth("operator"))
    assert bad.status_code == 422
    import httpx

    strict = own_app(validity="refuse")
    transport = httpx.ASGITransport(app=strict, raise_app_exceptions=False)
    async with httpx.AsyncClient(transport=transport, base_url="http://service.test") as c:
        r = await c.get(url, params={"at": _iso(fix + timedelta(days=5))}, headers=auth("operator"))
    assert r.status_code == 422 and "validity policy 'refuse'" in r.json()["detail"]
    unknown = await client.get("/drifters/no-such-drifter/prediction", headers=auth("operator"))
    assert unknown.status_code == 404


async def test_surfacing_interval_makes_a_drifter_due_and_overdue(client, auth, drifter_id, make_log):
    summary = await _upload(client, drifter_id, make_log(903, steps=2))
    r = await client.patch(f"/drifters/{drifter_id}", json={"surfacing_interval_s": 86400}, headers=auth("operator"))
    assert r.status_code == 200, r.text
    out = r.json()
    fix = _fix_time(summary)
    assert datetime.fromisoformat(out["due_at"].replace("Z", "+00:00")) == fix + timedelta(days=1)
    assert out["overdue"] is True  # the sample's logs are from 2024
    listed = (await client.get(f"/drifters/{drifter_id}", headers=auth("operator"))).json()
    assert listed["surfacing_interval_s"] == 86400 and listed["overdue"] is True
    assert (await client.patch(f"/drifters/{drifter_id}", json={"surfacing_interval_s": -1})).status_code == 422
    assert (await client.patch(f"/drifters/{drifter_id}", json={"interval": 5})).status_code == 422
    cleared = await client.patch(f"/drifters/{drifter_id}", json={"surfacing_interval_s": None})
    assert cleared.json()["overdue"] is False and cleared.json()["due_at"] is None
    r = await client.patch("/drifters/nobody", json={"surfacing_interval_s": 3600}, headers=auth("operator"))
    assert r.status_code == 404
    r = await client.patch(f"/drifters/{drifter_id}", json={"surfacing_interval_s": 3600}, headers=auth("drifter", drifter_id))
    assert r.status_code == 403


def test_default_time_is_the_due_time_ahead_else_the_coming_hour():
    from service.api.routes.prediction import default_time

    now = datetime(2026, 1, 2, 10, 20, 5, tzinfo=UTC)
    assert default_time(now + timedelta(days=1), now) == now + timedelta(days=1)
    assert default_time(now - timedelta(days=1), now) == datetime(2026, 1, 2, 11, tzinfo=UTC)
    assert default_time(None, datetime(2026, 1, 2, 11, tzinfo=UTC)) == datetime(2026, 1, 2, 11, tzinfo=UTC)


def _overdue_pass(app, settings, dests, now: datetime) -> int:
    services = app.state.services
    with services.sessions() as session:
        return queue_overdue(
            session, services.registry, dests, grace_s=settings.overdue_grace_s, max_horizon_s=30 * 86400.0, now=now
        )


def _overdue_rows(app, drifter_id: str) -> list[Delivery]:
    with app.state.services.sessions() as s:
        return list(s.scalars(select(Delivery).where(Delivery.drifter_id == drifter_id, Delivery.event == "overdue")))


async def test_overdue_event_once_per_spell_to_a_webhook(app, client, settings, auth, drifter_id, make_log, receiver):  # noqa: F811
    _drain(app)
    name = f"hook-{uuid.uuid4().hex[:8]}"
    hook = WebhookConfig(url=receiver.url, secret="k", events=["overdue"], name=name)
    fwd = _forwarder(settings, forward_webhooks=[hook])
    dests = destinations(settings.model_copy(update={"forward_webhooks": [hook]}))
    first = await _upload(client, drifter_id, make_log(904, steps=2))
    fix = _fix_time(first)
    await client.patch(f"/drifters/{drifter_id}", json={"surfacing_interval_s": 2 * 86400}, headers=auth("operator"))
    grace = timedelta(seconds=settings.overdue_grace_s)
    # due at fix + 2 d, overdue from fix + 2 d + grace
    _overdue_pass(app, settings, dests, fix + timedelta(days=2))
    assert _overdue_rows(app, drifter_id) == []  # due, not overdue yet
    check = fix + timedelta(days=2) + grace + timedelta(hours=1)
    assert _overdue_pass(app, settings, dests, check) >= 1
    _overdue_pass(app, settings, dests, check + timedelta(hours=6))
    assert len(_overdue_rows(app, drifter_id)) == 1  # same spell: once
    fwd.run_once()
    fwd.run_once()  # no second copy
    fwd.close()
    mine = [json.loads(r["body"]) for r in receiver.handled()]
    mine = [d for d in mine if d["drifter_id"] == drifter_id]
    assert len(mine) == 1
    event = mine[0]
    assert event["event"] == "overdue" and event["event_id"] == f"{drifter_id}/{first['log_id']}/overdue"
    data = event["data"]
    assert data["prediction"]["predictions"][0]["time"] == _iso(check)
    assert data["prediction"]["predictions"][0]["regions"][1]["polygon"]["type"] == "MultiPolygon"
    assert data["prediction_error"] is None and data["surfacing_interval_s"] == 2 * 86400

    # a new log ends the spell; the next one raises again, from the new fix
    start = datetime.fromisoformat(make_log(905).start_time.isoformat()) + timedelta(hours=6)
    second = await _upload(client, drifter_id, make_log(905, steps=3, start_time=start))
    with app.state.services.sessions() as s:
        assert s.get(Drifter, drifter_id).last_log_id == second["log_id"]
    later = _fix_time(second) + timedelta(days=3)
    assert _overdue_pass(app, settings, dests, later) >= 1
    rows = _overdue_rows(app, drifter_id)
    assert sorted(r.payload["log_id"] for r in rows) == sorted([first["log_id"], second["log_id"]])


@pytest.mark.skipif(not _broker_up(), reason=f"no MQTT broker on {MQTT_HOST}:{MQTT_PORT} (Mosquitto)")
async def test_overdue_event_reaches_the_mqtt_broker(app, client, settings, auth, drifter_id, make_log):
    _drain(app)
    with mqtt_subscription(lambda got: any(m.topic.endswith("/overdue") for m in got)) as subscription:
        update = {"forward_mqtt_url": f"mqtt://{MQTT_HOST}:{MQTT_PORT}",
                  "forward_mqtt_topic_prefix": subscription.prefix, "forward_mqtt_events": ["overdue"]}
        fwd = _forwarder(settings, **update)
        summary = await _upload(client, drifter_id, make_log(906, steps=2))
        await client.patch(f"/drifters/{drifter_id}", json={"surfacing_interval_s": 86400}, headers=auth("operator"))
        check = _fix_time(summary) + timedelta(days=2)
        assert _overdue_pass(app, settings, destinations(settings.model_copy(update=update)), check) >= 1
        deadline = time.monotonic() + 10
        while not subscription.arrived.is_set() and time.monotonic() < deadline:
            fwd.run_once()
            subscription.arrived.wait(0.2)
        fwd.close()
        assert subscription.arrived.is_set()
    (msg,) = [m for m in subscription.got if m.topic == f"{subscription.prefix}/{drifter_id}/overdue"]
    doc = json.loads(msg.payload)
    assert msg.qos == 1 and doc["event"] == "overdue" and doc["log_id"] == summary["log_id"]
    assert doc["data"]["prediction"]["predictions"][0]["time"] == _iso(check)
