"""Forwarding (``service.forwarding``): the events of each done log go to a real local webhook
receiver, signed (HMAC-SHA256 over ``timestamp.body``, checked here with hashlib, not with the
service's own function), at least once (a receiver failing its first answers gets them after
back-off, the failures visible in ``GET /forwarding`` meanwhile; a forwarder dying between sending
and marking sends again), and to the real Mosquitto broker of the machine at QoS 1. Events:
``surfaced`` for every done log, ``entered_region`` only when the region changed, ``left_domain``
only for a track ending outside (cell -1)."""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np
import paho.mqtt.client as mqtt
import pytest
from paho.mqtt.enums import CallbackAPIVersion
from sqlalchemy import select, update

from service.forwarding.config import destinations
from service.forwarding.outbox import queue_events
from service.forwarding.runner import Forwarder
from service.services import make_services
from service.settings import Settings, WebhookConfig
from service.storage.tables import Delivery, Log, Region, TrackRecord

pytestmark = pytest.mark.anyio

MQTT_HOST, MQTT_PORT = "127.0.0.1", 1883


@dataclass
class Receiver:
    """A webhook receiver on 127.0.0.1 answering 503 to its first ``fail_first`` requests."""

    fail_first: int = 0
    requests: list[dict[str, Any]] = field(default_factory=list)
    url: str = ""

    def handled(self) -> list[dict[str, Any]]:
        return [r for r in self.requests if r["status"] == 204]


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    rec = Receiver()
    lock = threading.Lock()

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:  # noqa: N802 (http.server's name)
            body = self.rfile.read(int(self.headers["Content-Length"]))
            with lock:
                status = 503 if len(rec.requests) < rec.fail_first else 204
                rec.requests.append(
                    {"headers": dict(self.headers), "body": body, "at": time.monotonic(), "status": status}
                )
            self.send_response(status)
            self.send_header("Content-Length", "0")
            self.end_headers()

        def log_message(self, *args: object) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    rec.url = f"http://127.0.0.1:{server.server_address[1]}/hook"
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield rec
    server.shutdown()
    server.server_close()


def _forwarder(settings: Settings, **forward: Any) -> Forwarder:
    return Forwarder(make_services(settings.model_copy(update=forward)))


def _drain(app) -> None:
    """Mark what earlier tests left in the outbox as forwarded (to no destination)."""
    with app.state.services.sessions() as session:
        while queue_events(session, []):
            pass


async def _upload(client, drifter_id, log) -> dict:
    r = await client.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
    assert r.status_code == 201, r.text
    return r.json()


def _expected_signature(secret: str, timestamp: str, body: bytes) -> str:
    return "sha256=" + hmac.new(secret.encode(), timestamp.encode() + b"." + body, hashlib.sha256).hexdigest()


async def test_webhook_gets_signed_events_after_failures_with_back_off_visible_in_status(
    app, client, settings, drifter_id, make_log, receiver, auth
):
    _drain(app)
    receiver.fail_first = 4
    name, secret = f"hook-{uuid.uuid4().hex[:8]}", "s3cr3t"
    hook = WebhookConfig(url=receiver.url, secret=secret, events=["track", "surfaced"], name=name)
    fwd = _forwarder(settings, forward_webhooks=[hook], forward_retry_base_s=0.2, forward_retry_max_s=5.0)
    summary = await _upload(client, drifter_id, make_log(801, steps=8))

    queued, first = fwd.run_once()
    assert queued == 1 and (first.delivered, first.failed) == (0, 1)  # the receiver is down: one try, then wait
    r = await client.get("/forwarding", headers=auth("operator"))
    assert r.status_code == 200
    status = r.json()
    (dest,) = [d for d in status["destinations"] if d["name"] == name]
    assert (dest["pending"], dest["delivered"], dest["configured"]) == (2, 0, False)  # the app has no forwarding set
    assert "HTTP 503" in dest["last_error"]
    failing = [f for f in status["failing"] if f["destination"] == name]
    assert [(f["event"], f["attempts"], f["log_id"]) for f in failing] == [("track", 1, summary["log_id"])]

    deadline = time.monotonic() + 30
    while len(receiver.handled()) < 2 and time.monotonic() < deadline:
        fwd.run_once()
        time.sleep(0.05)
    fwd.close()
    assert len(receiver.handled()) == 2 and len(receiver.requests) == 6

    # back-off per delivery: its attempts were spaced 0.2 s, then 0.4 s (doubling), not much more
    attempts: dict[str, list[float]] = {}
    for req in receiver.requests:
        attempts.setdefault(req["headers"]["X-Driftloc-Delivery"], []).append(req["at"])
    assert sorted(len(a) for a in attempts.values()) == [3, 3]
    for times in attempts.values():
        gaps = np.diff(times)
        assert 0.19 <= gaps[0] < 0.2 + 1.0 and 0.39 <= gaps[1] < 0.4 + 1.0, gaps  # 10 ms for the clocks

    documents = {}
    for req in receiver.handled():
        h = req["headers"]
        assert h["X-Driftloc-Signature"] == _expected_signature(secret, h["X-Driftloc-Timestamp"], req["body"])
        assert abs(int(h["X-Driftloc-Timestamp"]) - time.time()) < 60
        doc = json.loads(req["body"])
        assert h["X-Driftloc-Event"] == doc["event"]
        documents[doc["event"]] = doc
    assert set(documents) == {"track", "surfaced"}  # the webhook asked for these two only
    assert documents["track"]["data"] == summary
    assert documents["track"]["event_id"] == f"{drifter_id}/{summary['log_id']}/track"
    assert documents["surfaced"]["data"]["position"] == summary["last"]
    assert documents["surfaced"]["time"] == summary["last"]["time"]

    r = await client.get("/forwarding", headers=auth("operator"))
    (dest,) = [d for d in r.json()["destinations"] if d["name"] == name]
    assert (dest["pending"], dest["delivered"], dest["failed"]) == (0, 2, 0)
    assert not [f for f in r.json()["failing"] if f["destination"] == name]


async def test_a_forwarder_dying_between_sending_and_marking_sends_again(
    app, client, settings, drifter_id, make_log, receiver
):
    _drain(app)
    name = f"hook-{uuid.uuid4().hex[:8]}"
    fwd = _forwarder(
        settings, forward_webhooks=[WebhookConfig(url=receiver.url, secret="k", events=["track"], name=name)]
    )
    send = fwd.senders[name]

    class Killed(BaseException):
        pass

    def send_then_die(*args: Any) -> None:
        send(*args)
        raise Killed  # the process dies before its transaction commits

    fwd.senders[name] = send_then_die
    await _upload(client, drifter_id, make_log(802, steps=6))
    with pytest.raises(Killed):
        fwd.run_once()
    fwd.senders[name] = send
    fwd.run_once()
    fwd.close()
    ids = [r["headers"]["X-Driftloc-Delivery"] for r in receiver.handled()]
    assert len(ids) == 2 and ids[0] == ids[1]  # the same delivery twice: at least once, never lost
    with app.state.services.sessions() as session:
        (row,) = session.scalars(select(Delivery).where(Delivery.destination == name)).all()
        assert (row.state, row.attempts) == ("delivered", 1)


async def test_a_delivery_is_given_up_after_the_most_attempts(
    app, client, settings, drifter_id, make_log, receiver, auth
):
    _drain(app)
    receiver.fail_first = 100
    name = f"hook-{uuid.uuid4().hex[:8]}"
    fwd = _forwarder(
        settings,
        forward_webhooks=[WebhookConfig(url=receiver.url, secret="k", events=["track"], name=name)],
        forward_retry_base_s=0.01,
        forward_max_attempts=3,
    )
    await _upload(client, drifter_id, make_log(803, steps=6))
    deadline = time.monotonic() + 20
    while len(receiver.requests) < 3 and time.monotonic() < deadline:
        fwd.run_once()
        time.sleep(0.02)
    for _ in range(3):
        fwd.run_once()
        time.sleep(0.02)
    fwd.close()
    assert len(receiver.requests) == 3
    r = await client.get("/forwarding", headers=auth("operator"))
    (dest,) = [d for d in r.json()["destinations"] if d["name"] == name]
    assert (dest["pending"], dest["failed"]) == (0, 1)
    (f,) = [f for f in r.json()["failing"] if f["destination"] == name]
    assert (f["state"], f["attempts"], f["next_attempt_at"]) == ("failed", 3, None)


def _events_of(fwd: Forwarder, app, drifter_id: str) -> list[dict[str, Any]]:
    fwd.run_once()
    with app.state.services.sessions() as session:
        rows = session.scalars(select(Delivery).where(Delivery.drifter_id == drifter_id).order_by(Delivery.id)).all()
        return [r.payload for r in rows]


async def test_entered_region_only_when_the_region_changes_and_left_domain_only_outside(
    app, client, settings, drifter_id, make_log, receiver
):
    _drain(app)
    hook = WebhookConfig(url=receiver.url, secret="k", events=["entered_region", "left_domain"], name=f"h-{drifter_id}")
    fwd = _forwarder(settings, forward_webhooks=[hook])
    # seed 805: a track that stays in the open sample's domain (804's leaves it: open edges)
    first = await _upload(client, drifter_id, make_log(805, steps=6))
    assert _events_of(fwd, app, drifter_id) == []  # a first track enters nothing and ended inside

    # the same drifter's next track ends in the same region: no event; then a region of another label
    log2 = make_log(805, steps=6, log_id="log-805-b", start_time="2024-10-17T09:00:00Z")
    await _upload(client, drifter_id, log2)
    assert _events_of(fwd, app, drifter_id) == []
    with app.state.services.sessions() as session:
        pk = session.scalar(select(Log.id).where(Log.drifter_id == drifter_id, Log.log_id == "log-805-b"))
        session.execute(update(Region).where(Region.log_pk == pk).values(label="B_99", kind="attractor"))
        session.commit()
    third = await _upload(
        client, drifter_id, make_log(805, steps=6, log_id="log-805-c", start_time="2024-10-17T12:00:00Z")
    )
    (entered,) = _events_of(fwd, app, drifter_id)
    assert entered["event"] == "entered_region" and entered["log_id"] == "log-805-c"
    assert entered["data"]["previous_region"] == {"label": "B_99", "kind": "attractor"}
    assert entered["data"]["previous_log_id"] == "log-805-b"
    assert entered["data"]["region"]["label"] == third["region"]["label"] == first["region"]["label"]

    # a track whose last point has left the domain (cell -1, as models with open edges store it)
    fourth = await _upload(
        client, drifter_id, make_log(805, steps=6, log_id="log-805-d", start_time="2024-10-17T15:00:00Z")
    )
    with app.state.services.sessions() as session:
        pk = session.scalar(select(Log.id).where(Log.drifter_id == drifter_id, Log.log_id == "log-805-d"))
        record = session.get(TrackRecord, pk)
        cells = np.frombuffer(record.cells, dtype="<i4").copy()
        cells[-1] = -1
        record.cells = cells.tobytes()
        session.commit()
    events = _events_of(fwd, app, drifter_id)
    fwd.close()
    assert [e["event"] for e in events] == ["entered_region", "left_domain"]
    assert events[1]["log_id"] == fourth["log_id"] and events[1]["data"]["position"]["lat"] == fourth["last"]["lat"]


def _broker_up() -> bool:
    try:
        socket.create_connection((MQTT_HOST, MQTT_PORT), timeout=2).close()
        return True
    except OSError:
        return False


@dataclass
class Subscription:
    """What a subscriber to ``prefix/#`` received; ``arrived`` is set once ``enough(got)``."""

    prefix: str
    got: list[mqtt.MQTTMessage] = field(default_factory=list)
    arrived: threading.Event = field(default_factory=threading.Event)


@contextmanager
def mqtt_subscription(enough: Callable[[list[mqtt.MQTTMessage]], bool]) -> Iterator[Subscription]:
    """A QoS 1 subscriber on the real broker to a fresh topic prefix, subscribed when entered."""
    out = Subscription(f"driftloc-test-{uuid.uuid4().hex[:8]}")
    subscribed = threading.Event()
    sub = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"sub-{out.prefix}")
    sub.on_subscribe = lambda *a: subscribed.set()

    def on_message(_c: Any, _u: Any, msg: mqtt.MQTTMessage) -> None:
        out.got.append(msg)
        if enough(out.got):
            out.arrived.set()

    sub.on_message = on_message
    sub.connect(MQTT_HOST, MQTT_PORT)
    sub.loop_start()
    try:
        sub.subscribe(f"{out.prefix}/#", qos=1)
        assert subscribed.wait(10)
        yield out
    finally:
        sub.disconnect()
        sub.loop_stop()


@pytest.mark.skipif(not _broker_up(), reason=f"no MQTT broker on {MQTT_HOST}:{MQTT_PORT} (Mosquitto)")
async def test_mqtt_subscriber_receives_the_track_summary_at_qos_1(app, client, settings, drifter_id, make_log):
    _drain(app)
    with mqtt_subscription(lambda got: len(got) >= 2) as subscription:
        prefix = subscription.prefix
        fwd = _forwarder(settings, forward_mqtt_url=f"mqtt://{MQTT_HOST}:{MQTT_PORT}", forward_mqtt_topic_prefix=prefix)
        summary = await _upload(client, drifter_id, make_log(805, steps=6))
        _, done = fwd.run_once()
        fwd.close()
        assert (done.delivered, done.failed) == (2, 0)  # track and surfaced, both acknowledged by the broker
        assert subscription.arrived.wait(10)
    got = subscription.got
    by_topic = {m.topic: m for m in got}
    track = by_topic[f"{prefix}/{drifter_id}/track"]
    assert track.qos == 1 and json.loads(track.payload)["data"] == summary
    assert json.loads(by_topic[f"{prefix}/{drifter_id}/surfaced"].payload)["data"]["position"] == summary["last"]


async def test_forwarding_status_is_for_operators(anon_client, client, auth, drifter_id):
    assert (await anon_client.get("/forwarding")).status_code == 401
    assert (await client.get("/forwarding", headers=auth("drifter", drifter_id))).status_code == 403
    r = await client.get("/forwarding", headers=auth("operator"))
    assert r.status_code == 200 and {"destinations", "unqueued_logs", "failing"} <= set(r.json())


def test_configuration_from_the_environment_and_bad_event_names(monkeypatch):
    monkeypatch.setenv(
        "DRIFTLOC_FORWARD_WEBHOOKS",
        json.dumps(
            [
                {"url": "https://ops.example/hook?token=x", "secret": "a"},
                {"url": "https://ops.example/other", "secret": "b", "events": ["track"], "name": "ops"},
            ]
        ),
    )
    monkeypatch.setenv("DRIFTLOC_FORWARD_MQTT_URL", "mqtt://user:pw@broker:1884")
    monkeypatch.setenv("DRIFTLOC_FORWARD_MQTT_EVENTS", "track,left_domain")
    found = destinations(Settings(_env_file=None))
    assert [(d.name, d.kind, sorted(d.events)) for d in found] == [
        ("https://ops.example/hook", "webhook", ["entered_region", "left_domain", "overdue", "surfaced", "track"]),
        ("ops", "webhook", ["track"]),
        ("mqtt://broker:1884/driftloc", "mqtt", ["left_domain", "track"]),  # no password in the name
    ]
    monkeypatch.setenv("DRIFTLOC_FORWARD_MQTT_EVENTS", "track,surfaced,landed")
    with pytest.raises(ValueError, match="unknown event type.*'landed'"):
        destinations(Settings(_env_file=None))


def test_forward_command_runs_one_pass_and_refuses_a_bad_configuration(tmp_path, monkeypatch, capsys, new_database):
    from service.cli.main import main
    from service.settings import get_settings

    with new_database() as url:
        for name in [k for k in os.environ if k.startswith("DRIFTLOC_")]:
            monkeypatch.delenv(name)
        monkeypatch.setenv("DRIFTLOC_DATABASE_URL", url)
        monkeypatch.setenv("DRIFTLOC_BOOTSTRAP_SAMPLE", "false")
        monkeypatch.chdir(tmp_path)
        get_settings.cache_clear()
        try:
            assert main(["migrate"]) == 0
            assert main(["forward", "--once"]) == 0  # nothing to forward, no destination
            monkeypatch.setenv(
                "DRIFTLOC_FORWARD_WEBHOOKS", '[{"url": "http://127.0.0.1:9/x", "secret": "k", "events": ["tracks"]}]'
            )
            get_settings.cache_clear()
            assert main(["forward", "--once"]) == 2
            assert "unknown event type(s) 'tracks'" in capsys.readouterr().err
        finally:
            get_settings.cache_clear()


async def test_delivered_deliveries_are_pruned_after_the_retention_the_others_stay(
    app, client, settings, drifter_id, make_log, receiver
):
    _drain(app)
    receiver.fail_first = 1
    name = f"hook-{uuid.uuid4().hex[:8]}"
    hook = WebhookConfig(url=receiver.url, secret="k", events=["track", "surfaced"], name=name)
    fwd = _forwarder(settings, forward_webhooks=[hook], forward_retry_base_s=600.0, forward_keep_delivered_s=3600.0)
    await _upload(client, drifter_id, make_log(806, steps=6))
    fwd.run_once()  # track fails (retried in 10 min), surfaced is left for the next pass
    fwd.run_once()  # surfaced delivered
    with app.state.services.sessions() as session:
        rows = session.scalars(select(Delivery).where(Delivery.destination == name).order_by(Delivery.id)).all()
        assert [(r.event, r.state) for r in rows] == [("track", "pending"), ("surfaced", "delivered")]
        for r in rows:  # two hours ago
            r.created_at -= timedelta(hours=2)
            if r.delivered_at is not None:
                r.delivered_at -= timedelta(hours=2)
        session.commit()
    fwd.run_once()
    fwd.close()
    with app.state.services.sessions() as session:
        rows = session.scalars(select(Delivery).where(Delivery.destination == name)).all()
        assert [(r.event, r.state) for r in rows] == [("track", "pending")]


@pytest.mark.skipif(not os.environ.get("DRIFTLOC_TEST_DATABASE_URL"), reason="PostgreSQL only (SKIP LOCKED)")
async def test_two_forwarders_share_the_work_without_sending_twice(
    app, client, settings, drifter_id, make_log, receiver
):
    _drain(app)
    name = f"hook-{uuid.uuid4().hex[:8]}"
    hook = WebhookConfig(url=receiver.url, secret="k", name=name)
    forwarders = [_forwarder(settings, forward_webhooks=[hook]) for _ in range(2)]
    for k in range(4):
        await _upload(client, drifter_id, make_log(810 + k, steps=6))
    errors: list[BaseException] = []

    def run(fwd: Forwarder) -> None:
        try:
            for _ in range(5):
                fwd.run_once()
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(f,)) for f in forwarders]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    for f in forwarders:
        f.close()
    assert not errors
    ids = [r["headers"]["X-Driftloc-Delivery"] for r in receiver.handled()]
    with app.state.services.sessions() as session:
        rows = session.scalars(select(Delivery).where(Delivery.destination == name)).all()
    # each log's track and surfaced events, plus "left the domain" for the logs whose track ends
    # outside the open-edged sample: every delivery sent, each exactly once
    assert sum(r.event in ("track", "surfaced") for r in rows) == 8
    assert all(r.state == "delivered" for r in rows)
    assert sorted(ids) == sorted(str(r.id) for r in rows)
