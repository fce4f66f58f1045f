"""The zenoh gateway with real zenoh sessions on loopback (no scouting): a log sent over zenoh is
answered like HTTP and its track read over HTTP; duplicates are stored once; malformed payloads
get error replies and the gateway keeps serving. Waits are on liveliness, matching status and
replies (with deadlines), never on sleeps; every session is closed."""

from __future__ import annotations

import json
import queue
import threading
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select, update

from driftloc.hmm import localize
from service.cli.main import main
from service.client.drifter import DrifterClient, GatewayUnavailable, RetryPolicy, UploadRefused, client_options
from service.client.protocol import ZenohOptions, gateway_key, log_key, track_key, wait_for_gateway
from service.gateway.server import Gateway
from service.storage.tables import Log
from tests.service.test_service_heading_logs import heading_log
from tests.support.localserver import free_port

pytestmark = pytest.mark.anyio

WAIT_S = 15.0  # deadline of every wait (they end as soon as the event happens)


@pytest.fixture
def key(api_keys) -> str:
    """The key uploads carry (admin: any drifter id; access control is tested in test_service_auth)."""
    return api_keys["admin"]


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def start_gateway(app, endpoint) -> Iterator[Callable[..., Gateway]]:
    """``start_gateway(**options)``: a gateway on the test app's services, listening on
    ``endpoint``; closed (with its session) afterwards."""
    opened: list[tuple[Gateway, Any]] = []

    def _start(**kwargs: Any) -> Gateway:
        session = ZenohOptions(mode="peer", listen=[endpoint], scouting=False).open()
        gateway = Gateway(app.state.services, session, gateway_id=f"test-{uuid.uuid4().hex[:8]}", **kwargs)
        opened.append((gateway, session))
        return gateway.start()

    yield _start
    for gateway, session in opened:
        gateway.close()
        session.close()


@pytest.fixture
def drifter(start_gateway, endpoint) -> Iterator[DrifterClient]:
    """A drifter's client session connected to a running gateway (its token seen)."""
    gateway = start_gateway()
    with DrifterClient(client_options([endpoint]), retry=RetryPolicy(attempts=3, first_delay_s=0.05)) as client:
        assert wait_for_gateway(client.session, WAIT_S) == [gateway_key(gateway.gateway_id)]
        yield client


def _stored(app, drifter_id: str) -> int:
    with app.state.services.sessions() as s:
        return s.scalar(select(func.count()).select_from(Log).where(Log.drifter_id == drifter_id))


@contextmanager
def _published_tracks(client: DrifterClient, drifter_id: str) -> Iterator[queue.Queue[dict]]:
    """The track summaries published for ``drifter_id`` while the block runs, as they arrive."""
    published: queue.Queue[dict] = queue.Queue()
    subscriber = client.session.declare_subscriber(
        track_key(drifter_id), lambda s: published.put(json.loads(s.payload.to_bytes()))
    )
    try:
        yield published
    finally:
        subscriber.undeclare()


def _without(doc: dict, *keys: str) -> dict:
    return {k: v for k, v in doc.items() if k not in keys}


async def test_log_over_zenoh_is_answered_like_http_and_its_track_read_over_http(
    app, client, drifter, drifter_id, make_log, key
):
    log = make_log(90, steps=20)
    with _published_tracks(drifter, drifter_id) as published:
        result = drifter.send(drifter_id, log.model_dump_json().encode(), api_key=key, timeout_s=WAIT_S)
        summary = result.summary
        assert not result.replayed and summary["status"] == "done" and summary["n_steps"] == 20
        assert published.get(timeout=WAIT_S) == summary  # the new track summary, published

    stored = (await client.get(summary["url"])).json()
    assert _without(stored, "raw") == summary
    track = (await client.get(f"/drifters/{drifter_id}/track")).json()
    assert len(track["geometry"]["coordinates"]) == 21
    assert track["geometry"]["coordinates"][-1] == [summary["last"]["lon"], summary["last"]["lat"]]

    # the same log over HTTP (another drifter) gets the same answer
    other = f"{drifter_id}-http"
    over_http = (await client.post(f"/drifters/{other}/logs", json=log.model_dump(mode="json"))).json()
    volatile = ("drifter_id", "url", "track_url", "received_at", "processed_at")
    assert _without(over_http, *volatile) == _without(summary, *volatile)


async def test_duplicate_zenoh_uploads_are_stored_once(app, start_gateway, endpoint, drifter_id, make_log, key):
    # one pool thread: uploads are handled in the order they arrive, so the last answer comes
    # after every earlier upload was processed
    gateway = start_gateway(threads=1)
    payload = make_log(91, steps=12).model_dump_json().encode()
    with DrifterClient(client_options([endpoint])) as drifter:
        assert wait_for_gateway(drifter.session, WAIT_S) == [gateway_key(gateway.gateway_id)]
        first = drifter.send(drifter_id, payload, api_key=key, timeout_s=WAIT_S)
        drifter.put(drifter_id, payload, api_key=key, wait_s=WAIT_S)  # fire-and-forget duplicate
        again = drifter.send(drifter_id, payload, api_key=key, timeout_s=WAIT_S)
    assert not first.replayed and again.replayed
    assert again.summary == first.summary
    assert _stored(app, drifter_id) == 1


async def test_concurrent_duplicate_zenoh_uploads_get_one_stored_result(app, drifter, drifter_id, make_log, key):
    payload = make_log(92, steps=12).model_dump_json().encode()
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda _: drifter.send(drifter_id, payload, api_key=key, timeout_s=WAIT_S), range(4)))
    assert len({json.dumps(r.summary, sort_keys=True) for r in results}) == 1
    assert sum(not r.replayed for r in results) == 1
    assert _stored(app, drifter_id) == 1


async def test_a_put_is_ingested_and_its_track_published(client, drifter, drifter_id, make_log, key):
    log = make_log(93, steps=8)
    with _published_tracks(drifter, drifter_id) as published:
        drifter.put(drifter_id, log.model_dump_json().encode(), api_key=key, wait_s=WAIT_S)
        summary = published.get(timeout=WAIT_S)
    assert summary["log_id"] == log.log_id and summary["status"] == "done"
    assert (await client.get(summary["url"])).json()["status"] == "done"


async def test_tracks_of_http_uploads_and_of_reprocessed_logs_are_published_too(
    app, client, drifter, drifter_id, make_log
):
    from service.ingest.pipeline import reprocess_log

    with _published_tracks(drifter, drifter_id) as published:
        over_http = await client.post(f"/drifters/{drifter_id}/logs", json=make_log(95, steps=8).model_dump(mode="json"))
        assert over_http.status_code == 201
        assert published.get(timeout=WAIT_S) == over_http.json()  # published by the gateway's outbox
        log = make_log(96, steps=8)
        stored = await client.post(  # no model at that depth: stored unmatched, nothing published
            f"/drifters/{drifter_id}/logs", json={**log.model_dump(mode="json"), "depth_m": 50.0}
        )
        assert stored.status_code == 422
        services = app.state.services
        with services.sessions() as session:  # reprocessed once a model covers it (as after a rebuild)
            row = session.scalars(select(Log).where(Log.drifter_id == drifter_id, Log.log_id == log.log_id)).one()
            session.execute(
                update(Log).where(Log.id == row.id).values(depth_m=log.depth_m, raw=log.model_dump_json())
            )
            session.commit()
            session.refresh(row)
            out = reprocess_log(session, services.registry, row, options=services.ingest_options)
        assert out is not None and published.get(timeout=WAIT_S) == out.model_dump(mode="json")
        assert published.empty()


async def test_the_gateway_publishes_what_was_stored_while_it_could_not_reach_the_outbox(
    client, drifter, drifter_id, make_log, monkeypatch
):
    import service.gateway.server as gateway_module

    real, failures = gateway_module.publish_pending, []

    def unreachable_twice(*args, **kwargs):
        if len(failures) < 2:
            failures.append(1)
            raise ConnectionError("the database went away")
        return real(*args, **kwargs)

    monkeypatch.setattr(gateway_module, "publish_pending", unreachable_twice)
    with _published_tracks(drifter, drifter_id) as published:
        r = await client.post(f"/drifters/{drifter_id}/logs", json=make_log(97, steps=5).model_dump(mode="json"))
        assert r.status_code == 201
        assert published.get(timeout=WAIT_S) == r.json()  # after two failed passes and their back-off
        assert len(failures) == 2


async def test_malformed_payloads_get_error_replies_and_the_gateway_keeps_serving(
    app, client, drifter, drifter_id, make_log, key
):
    limit = app.state.services.settings.max_body_bytes
    cases: list[tuple[str, bytes, int, str]] = [
        (drifter_id, b"not json at all", 422, "validation-error"),
        (drifter_id, b'{"log_id": 5, "compass": []}', 422, "validation-error"),
        (drifter_id, b"[1, 2, 3]", 422, "validation-error"),
        (drifter_id, b'{"log": {"log_id": "x"}, "api_key": "k", "extra": 1}', 422, "validation-error"),
        (drifter_id, b"\xff\xfe\x00garbage", 422, "validation-error"),
        (drifter_id, b"{" + b" " * (limit + 1) + b"}", 413, "urn:driftloc:problem:body-too-large"),
        ("-not-an-id", make_log(94, steps=3).model_dump_json().encode(), 422, "invalid-input"),
    ]
    for target, payload, status, slug in cases:
        with pytest.raises(UploadRefused) as refused:
            drifter.send(target, payload, api_key=key, timeout_s=WAIT_S)
        problem = refused.value.problem
        assert problem["status"] == status, problem
        assert problem["type"].endswith(slug) and problem["instance"] == log_key(target)
    # the same bad body over HTTP gets the same problem (but for the instance)
    http = (
        await client.post(
            f"/drifters/{drifter_id}/logs",
            content=b'{"log_id": 5, "compass": []}',
            headers={"Content-Type": "application/json"},
        )
    ).json()
    with pytest.raises(UploadRefused) as refused:
        drifter.send(drifter_id, b'{"log_id": 5, "compass": []}', api_key=key, timeout_s=WAIT_S)
    assert _without(refused.value.problem, "instance") == _without(http, "instance")

    drifter.put(drifter_id, b"\x00 a broken put", api_key=key, wait_s=WAIT_S)  # no answer, no crash
    ok = drifter.send(drifter_id, make_log(95, steps=5).model_dump_json().encode(), api_key=key, timeout_s=WAIT_S)
    assert ok.summary["status"] == "done"


async def test_no_matching_model_is_an_error_reply_and_the_log_is_stored_unmatched(
    client, drifter, drifter_id, make_log, key
):
    log = make_log(96, steps=5, depth_m=50.0)
    with pytest.raises(UploadRefused) as refused:
        drifter.send(drifter_id, log.model_dump_json().encode(), api_key=key, timeout_s=WAIT_S)
    problem = refused.value.problem
    assert problem["status"] == 422 and problem["missing"] == ["depth"]
    assert (await client.get(problem["log_url"])).json()["status"] == "unmatched"


async def test_api_key_from_the_attachment_or_the_envelope_is_authenticated(
    monkeypatch, drifter, drifter_id, make_log, drifter_key, key
):
    from service.services import Services

    seen: list[str | None] = []
    real = Services.authenticate

    def spy(self: Services, api_key: str | None):
        seen.append(api_key)
        return real(self, api_key)

    monkeypatch.setattr(Services, "authenticate", spy)
    bare = make_log(97, steps=4).model_dump_json().encode()
    out = drifter.send(drifter_id, bare, api_key=f"Bearer {key}", timeout_s=WAIT_S)
    assert out.summary["status"] == "done"
    own = drifter_key(drifter_id)
    envelope = {"api_key": own, "log": make_log(98, steps=4).model_dump(mode="json")}
    out = drifter.send(drifter_id, json.dumps(envelope).encode(), timeout_s=WAIT_S)
    assert out.summary["log_id"] == "log-98"
    assert seen == [key, own]


async def test_client_waits_for_a_gateway_that_starts_later(app, endpoint, drifter_id, make_log, key):
    session = ZenohOptions(mode="peer", listen=[endpoint], scouting=False).open()
    try:
        with DrifterClient(client_options([endpoint])) as drifter:
            answer: queue.Queue[Any] = queue.Queue()
            payload = make_log(99, steps=4).model_dump_json().encode()
            sender = threading.Thread(
                target=lambda: answer.put(drifter.send(drifter_id, payload, api_key=key, wait_s=WAIT_S))
            )
            sender.start()
            with Gateway(app.state.services, session, gateway_id="late"):  # only now a queryable
                sender.join(WAIT_S)
                assert answer.get(timeout=1).summary["status"] == "done"
    finally:
        session.close()


def test_client_without_a_gateway_gives_up(endpoint):
    with pytest.raises(GatewayUnavailable):
        DrifterClient(client_options([endpoint]), connect_timeout_s=0.3)  # nobody listens


def test_send_log_command(drifter, drifter_id, endpoint, make_log, tmp_path: Path, capsys, key):
    path = tmp_path / "log.json"
    path.write_text(make_log(100, steps=6).model_dump_json())
    key = ["--api-key", key]
    assert main(["send-log", "--zenoh", endpoint, "--drifter", drifter_id, *key, str(path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "done" and out["drifter_id"] == drifter_id
    path.write_text('{"log_id": "bad"}')
    assert main(["send-log", "--zenoh", endpoint, "--drifter", drifter_id, *key, str(path)]) == 1
    assert json.loads(capsys.readouterr().out)["status"] == 422
    silent = f"tcp/127.0.0.1:{free_port()}"
    assert main(["send-log", "--zenoh", silent, "--drifter", drifter_id, "--wait", "0.3", str(path)]) == 2


async def test_uploads_without_a_valid_key_get_401_or_403_replies(app, drifter, drifter_id, make_log, drifter_key):
    payload = make_log(102, steps=4).model_dump_json().encode()
    for api_key, status in ((None, 401), ("dlk_nope", 401), (drifter_key("another-drifter"), 403)):
        with pytest.raises(UploadRefused) as refused:
            drifter.send(drifter_id, payload, api_key=api_key, timeout_s=WAIT_S)
        assert refused.value.problem["status"] == status, refused.value.problem
    assert _stored(app, drifter_id) == 0  # nothing stored for a refused upload
    envelope = {"api_key": drifter_key(drifter_id), "log": json.loads(payload)}
    ok = drifter.send(drifter_id, json.dumps(envelope).encode(), timeout_s=WAIT_S)
    assert ok.summary["status"] == "done" and _stored(app, drifter_id) == 1


async def test_a_heading_log_over_zenoh(client, drifter, drifter_id, make_log, sample_model, key):
    """A heading log in magnetic north goes through the gateway like a sector log."""
    log = heading_log(sample_model, make_log, 43, None)
    summary = drifter.send(drifter_id, log.model_dump_json().encode(), api_key=key, timeout_s=WAIT_S).summary
    assert summary["status"] == "done" and summary["wmm_model"] == "WMM-2020"
    expected = localize(sample_model.chain, log, groups=sample_model.groups)
    track = (await client.get(summary["track_url"])).json()
    assert track["properties"]["cells"] == expected.cells.tolist()
