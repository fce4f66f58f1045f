"""Back-pressure (issue 17): a bound on the requests in flight per process, answered 503
problem details past it, and a duplicate upload waiting on its twin holds no ingest thread."""

from __future__ import annotations

import json
import socket
import threading
import time

import anyio
import httpx
import pytest
import uvicorn

import service.ingest.pipeline as pipeline
from tests.support.localserver import free_port

pytestmark = pytest.mark.anyio


@pytest.fixture
def blocking_localize(monkeypatch):
    """Localizing a log whose id starts with ``slow`` waits for the returned event."""
    release = threading.Event()
    started = threading.Event()
    real = pipeline.localize

    def localize(hmm, compass_log, *args, **kw):
        if compass_log.log_id.startswith("slow"):
            started.set()
            assert release.wait(30)
        return real(hmm, compass_log, *args, **kw)

    monkeypatch.setattr(pipeline, "localize", localize)
    yield release, started
    release.set()


def _client(app, key):
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t",
                             headers={"Authorization": f"Bearer {key}"}, timeout=60)


async def _wait(event: threading.Event) -> None:
    with anyio.fail_after(20):
        while not event.is_set():
            await anyio.sleep(0.01)


async def test_a_duplicate_waiting_on_its_twin_holds_no_ingest_thread(
    own_app, api_keys, drifter_id, make_log, blocking_localize
):
    release, started = blocking_localize
    app = own_app(localize_concurrency=2, inflight_wait_s=20.0)
    slow = make_log(330, steps=6, log_id="slow-1").model_dump(mode="json")
    other = make_log(331, steps=6, log_id="quick-1").model_dump(mode="json")
    url = f"/drifters/{drifter_id}/logs"
    answers: dict[str, httpx.Response] = {}
    async with _client(app, api_keys["admin"]) as c, anyio.create_task_group() as tg:

        async def post(name, doc):
            answers[name] = await c.post(url, json=doc)

        tg.start_soon(post, "first", slow)
        await _wait(started)  # one ingest thread localizing
        tg.start_soon(post, "twin", slow)
        await anyio.sleep(0.3)  # the twin is waiting for the first
        # the second ingest thread is free for another drifter's upload, at once
        with anyio.fail_after(15):
            quick = await c.post(url, json=other)
        assert quick.status_code == 201, quick.text
        assert "first" not in answers and "twin" not in answers
        release.set()
    assert answers["first"].status_code == 201 and answers["twin"].status_code == 201
    assert answers["twin"].headers["Idempotent-Replayed"] == "true"


async def test_requests_past_the_in_flight_bound_are_503_before_their_body(
    own_app, api_keys, drifter_id, make_log, blocking_localize
):
    release, started = blocking_localize
    app = own_app(max_requests_in_flight=2, localize_concurrency=4)
    url = f"/drifters/{drifter_id}/logs"
    async with _client(app, api_keys["admin"]) as c, anyio.create_task_group() as tg:
        codes = []

        async def post(k):
            r = await c.post(url, json=make_log(340 + k, steps=6, log_id=f"slow-{k}").model_dump(mode="json"))
            codes.append(r.status_code)

        tg.start_soon(post, 0)
        tg.start_soon(post, 1)
        await _wait(started)
        await anyio.sleep(0.3)
        r = await c.get("/drifters")
        assert r.status_code == 503, r.text
        assert r.json()["type"] == "urn:driftloc:problem:overloaded" and r.headers["Retry-After"] == "1"
        assert (await c.get("/healthz")).status_code == 200  # liveness answers under load
        release.set()
    assert codes == [201, 201]
    assert (await _client(app, api_keys["admin"]).get("/drifters")).status_code == 200


async def test_a_storm_of_copies_of_one_upload_costs_one_ingest(
    own_app, api_keys, drifter_id, make_log, blocking_localize, monkeypatch
):
    """Byte-identical copies of an upload in progress wait for its answer on the event loop: one
    ingest thread, one pass through the database and one localization for the whole storm, and
    every copy gets the stored answer (``Idempotent-Replayed``). A copy with other bytes (the
    same log, formatted otherwise) goes through the database protocol and gets it too."""
    release, started = blocking_localize
    app = own_app(localize_concurrency=2, inflight_wait_s=20.0)
    services = app.state.services
    calls: list[str] = []
    real_upload = type(services).upload

    def counting(self, drifter, raw, **kw):
        calls.append(drifter)
        return real_upload(self, drifter, raw, **kw)

    monkeypatch.setattr(type(services), "upload", counting)
    doc = make_log(332, steps=6, log_id="slow-storm").model_dump(mode="json")
    body = httpx.Request("POST", "http://t", json=doc).content
    url = f"/drifters/{drifter_id}/logs"
    answers: list[httpx.Response] = []
    async with _client(app, api_keys["admin"]) as c, anyio.create_task_group() as tg:

        async def post(content: bytes) -> None:
            answers.append(await c.post(url, content=content, headers={"Content-Type": "application/json"}))

        tg.start_soon(post, body)
        await _wait(started)  # the first copy is localizing
        for _ in range(7):
            tg.start_soon(post, body)
        with anyio.fail_after(10):
            while len(services.twins) != 1 or len(calls) != 1:
                await anyio.sleep(0.01)
        await anyio.sleep(0.3)  # the copies are waiting: none took a thread
        assert len(calls) == 1 and answers == []
        release.set()
    assert [a.status_code for a in answers] == [201] * 8
    assert sum(a.headers.get("Idempotent-Replayed") == "true" for a in answers) == 7
    assert len({a.content for a in answers}) == 1 and len(calls) == 1
    assert len(services.twins) == 0  # nothing left behind
    async with _client(app, api_keys["admin"]) as c:
        formatted = await c.post(url, content=json.dumps(doc, indent=2), headers={"Content-Type": "application/json"})
    assert formatted.status_code == 201 and formatted.headers["Idempotent-Replayed"] == "true"
    assert len(calls) == 2


@pytest.fixture
def live_server(own_app):
    """``live_server(**settings)``: the app served by uvicorn on a loopback port in a thread, its
    (host, port); stopped afterwards."""
    servers: list[tuple[uvicorn.Server, threading.Thread]] = []

    def _start(**changes) -> tuple[str, int]:
        port = free_port()
        config = uvicorn.Config(own_app(**changes), host="127.0.0.1", port=port, log_level="warning", lifespan="on")
        server = uvicorn.Server(config)
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        servers.append((server, thread))
        deadline = time.monotonic() + 20
        while not server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.02)
        return "127.0.0.1", port

    yield _start
    for server, thread in servers:
        server.should_exit = True
        thread.join(10)


def _refused_then_closed(address: tuple[str, int], headers: str) -> bytes:
    """Send a request's head and the first KB of the body it announces, never the rest; what the
    server answers until it closes the connection (a timeout fails: it waited for the body)."""
    with socket.create_connection(address, timeout=5) as sock:
        sock.sendall(headers.encode() + b"\r\n" + b"x" * 1024)
        answer = b""
        while chunk := sock.recv(65536):  # socket.timeout: the server kept reading the body
            answer += chunk
    return answer


@pytest.mark.parametrize("refusal", ["413", "401"])
def test_a_request_refused_before_its_body_is_answered_and_its_connection_closed(
    live_server, api_keys, drifter_id, refusal
):
    """A 413 (by Content-Length) or a 401 is answered before the body is read, with ``Connection:
    close``, and the server closes the connection instead of receiving the announced body only to
    discard it (2 MB per oversized request from a misbehaving client)."""
    address = live_server(max_body_bytes=100_000)
    key = api_keys["admin"] if refusal == "413" else "dlk_0123456789ab_" + "A" * 43
    head = (
        f"POST /drifters/{drifter_id}/logs HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\n"
        f"Authorization: Bearer {key}\r\nContent-Length: 50000000\r\n"
    )
    answer = _refused_then_closed(address, head)
    status, _, rest = answer.partition(b"\r\n")
    assert status.startswith(f"HTTP/1.1 {refusal} ".encode()), answer
    assert b"connection: close" in rest.lower() and b"application/problem+json" in rest
