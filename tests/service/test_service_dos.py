"""No cheap denial of service through authentication (issue 17): a request with an unknown key
does not reach the database every time, an address sending many is answered 429 before any
lookup, key lookups never wait for SQLite's write lock, and loading models (seconds) holds no
database transaction."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator

import anyio
import httpx
import pytest
from sqlalchemy import event
from sqlalchemy.engine import make_url

pytestmark = pytest.mark.anyio

UNKNOWN = "dlk_0123456789ab_" + "A" * 43


def _client(app, address: str = "192.0.2.1", key: str | None = None) -> httpx.AsyncClient:
    transport = httpx.ASGITransport(app=app, client=(address, 40000))
    return httpx.AsyncClient(transport=transport, base_url="http://t",
                             headers={"Authorization": f"Bearer {key}"} if key else None)


@pytest.fixture
def key_lookups() -> Iterator:
    """``key_lookups(app)``: a list that collects the statements on ``api_keys`` it runs."""
    seen: list[tuple] = []

    def _watch(app):
        def record(_conn, _cursor, statement, *_):
            if "api_keys" in statement:
                seen.append(statement)
        event.listen(app.state.services.engine, "before_cursor_execute", record)
        return seen

    return _watch


async def test_an_unknown_key_is_looked_up_once_then_refused_from_memory(own_app, key_lookups):
    app = own_app(unknown_key_cache_s=60.0)
    lookups = key_lookups(app)
    async with _client(app, key=UNKNOWN) as c:
        for _ in range(20):
            assert (await c.get("/drifters")).status_code == 401
        assert len(lookups) == 1
        other = UNKNOWN.replace("A" * 43, "B" * 43)  # the same unknown id with another secret
        assert (await c.get("/drifters", headers={"Authorization": f"Bearer {other}"})).status_code == 401
    assert len(lookups) == 1


async def test_an_address_past_its_failures_gets_429_without_lookups(own_app, key_lookups, api_keys):
    app = own_app(max_auth_failures=5, auth_failure_window_s=60.0, unknown_key_cache_s=0.0)
    lookups = key_lookups(app)
    async with _client(app, "192.0.2.7") as bad:
        for k in range(5):
            key = f"dlk_{k:012x}_" + "A" * 43  # each a new unknown id
            assert (await bad.get("/drifters", headers={"Authorization": f"Bearer {key}"})).status_code == 401
        n = len(lookups)
        for k in range(5, 50):
            key = f"dlk_{k:012x}_" + "A" * 43
            r = await bad.get("/drifters", headers={"Authorization": f"Bearer {key}"})
            assert r.status_code == 429, r.text
        assert len(lookups) == n  # past the limit nothing reaches the database
        assert r.json()["type"] == "urn:driftloc:problem:too-many-failures"
        assert r.headers["content-type"] == "application/problem+json"
        assert 1 <= int(r.headers["Retry-After"]) <= 60
        # even a valid key from that address waits (a guesser gains nothing by finding one)
        assert (await bad.get("/drifters", headers={"Authorization": f"Bearer {api_keys['operator']}"})).status_code == 429
        assert (await bad.get("/healthz")).status_code == 200  # public paths stay open
    async with _client(app, "192.0.2.8", api_keys["operator"]) as honest:
        assert (await honest.get("/drifters")).status_code == 200


async def test_a_key_that_authenticated_is_not_locked_out_by_failures_at_its_address(own_app, api_keys):
    """One address, many clients (a NAT, a proxy whose forwarded addresses are not trusted): a
    client whose key authenticated before keeps being served while another locks the address
    out; failures with that key's id count for the key at the address they come from."""
    app = own_app(max_auth_failures=5, auth_failure_window_s=60.0, unknown_key_cache_s=0.0)
    shared, elsewhere = "192.0.2.20", "192.0.2.21"
    operator = api_keys["operator"]
    wrong_secret = operator[: -43] + "B" * 43  # the operator key's id, another secret
    async with _client(app, shared, operator) as honest, _client(app, shared) as bad:
        assert (await honest.get("/drifters")).status_code == 200  # its key authenticated here once
        for k in range(5):
            key = f"dlk_{k:012x}_" + "A" * 43
            assert (await bad.get("/drifters", headers={"Authorization": f"Bearer {key}"})).status_code == 401
        assert (await bad.get("/drifters", headers={"Authorization": f"Bearer {UNKNOWN}"})).status_code == 429
        assert (await bad.get("/drifters")).status_code == 429  # no key at all: the address's count
        assert (await honest.get("/drifters")).status_code == 200  # the known key: its own count
        for _ in range(5):  # someone elsewhere with the key's id and a wrong secret
            r = await bad.get("/drifters", headers={"Authorization": f"Bearer {wrong_secret}"})
            assert r.status_code == 401, r.text
        assert (await bad.get("/drifters", headers={"Authorization": f"Bearer {wrong_secret}"})).status_code == 429
    async with _client(app, elsewhere, wrong_secret) as guesser, _client(app, elsewhere, operator) as owner:
        assert (await guesser.get("/drifters")).status_code == 401  # elsewhere: counted there, afresh
        assert (await owner.get("/drifters")).status_code == 200


async def test_key_lookups_never_wait_for_the_sqlite_write_lock(own_app, database_url, api_keys):
    if not database_url.startswith("sqlite"):
        pytest.skip("SQLite's write lock")
    app = own_app(unknown_key_cache_s=0.0, api_key_cache_s=0.0)
    writer = sqlite3.connect(make_url(database_url).database, isolation_level=None)
    writer.execute("BEGIN IMMEDIATE")  # another process writing, for longer than any request
    try:
        with anyio.fail_after(10):  # the busy timeout is 30 s: a lookup taking the lock would hang
            async with _client(app) as c:
                for key in (UNKNOWN, api_keys["operator"]):
                    r = await c.get("/models", headers={"Authorization": f"Bearer {key}"})
                    assert r.status_code in (200, 401), r.text
                assert r.status_code == 200
    finally:
        writer.execute("ROLLBACK")
        writer.close()


def test_loading_models_holds_no_transaction(app, monkeypatch):
    services = app.state.services
    seen = []
    with services.readers() as session:
        real = services.registry.load

        def load(record):
            seen.append(session.in_transaction())
            return real(record)

        monkeypatch.setattr(services.registry, "load", load)
        assert services.registry.warm(session) >= 1
    assert seen and not any(seen)
