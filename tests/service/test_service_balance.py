"""Keep-alive clients spread over the ``serve`` workers: the shared load board, the
``Connection: close`` a crowded worker answers with, and a real ``serve --workers 2`` whose
clients all connected to one worker ending up on both."""

from __future__ import annotations

import http.client
import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import httpx
import pytest
from hypothesis import given
from hypothesis import strategies as st
from starlette.applications import Starlette
from starlette.responses import PlainTextResponse
from starlette.routing import Route

from service.balance import LoadBoard, RebalanceMiddleware
from service.localserver import running_service


def test_workers_see_each_others_counts_and_a_restarted_worker_starts_at_zero(tmp_path: Path):
    a, b = LoadBoard(tmp_path / "load", 2, 0), LoadBoard(tmp_path / "load", 2, 1)
    for _ in range(3):
        a.enter()
    b.enter()
    assert a.counts() == b.counts() == [3, 1]
    a.leave()
    assert b.counts() == [2, 1]
    again = LoadBoard(tmp_path / "load", 2, 0)  # worker 0 died and was restarted
    assert b.counts() == [0, 1] == again.counts()
    for board in (a, b, again):
        board.close()
    with pytest.raises(ValueError, match="worker 2 of 2"):
        LoadBoard(tmp_path / "load", 2, 2)


@given(counts=st.lists(st.integers(0, 50), min_size=2, max_size=8), slack=st.integers(0, 3))
def test_a_worker_is_crowded_exactly_when_above_its_share_and_never_all_are(tmp_path_factory, counts, slack):
    path = tmp_path_factory.mktemp("board") / "load"
    boards = [LoadBoard(path, len(counts), i, slack=slack) for i in range(len(counts))]
    for board, n in zip(boards, counts, strict=True):
        for _ in range(n):
            board.enter()
    share = math.ceil(sum(counts) / len(counts)) + slack
    assert [board.crowded() for board in boards] == [n > share for n in counts]
    assert not all(board.crowded() for board in boards)  # a reconnecting client has somewhere to go
    for board in boards:
        board.close()


def _app(board: LoadBoard, seen: list[list[int]]) -> RebalanceMiddleware:
    async def hello(request):
        seen.append(board.counts())
        return PlainTextResponse("hi")

    async def boom(request):
        raise RuntimeError("boom")

    return RebalanceMiddleware(Starlette(routes=[Route("/", hello), Route("/boom", boom)]), board)


@pytest.mark.anyio
async def test_a_crowded_worker_asks_the_client_to_reconnect(tmp_path: Path):
    board, other = LoadBoard(tmp_path / "load", 2, 0), LoadBoard(tmp_path / "load", 2, 1)
    seen: list[list[int]] = []
    transport = httpx.ASGITransport(app=_app(board, seen), raise_app_exceptions=False)
    async with httpx.AsyncClient(transport=transport, base_url="http://w") as client:
        r = await client.get("/")
        assert r.headers.get("connection") is None and seen[-1] == [1, 0]  # counted while served
        crowd = LoadBoard(tmp_path / "load", 2, 0)  # stands in for 3 more requests in flight here
        for _ in range(3):
            crowd.enter()
        r = await client.get("/")  # 4 of 4 in flight here: more than ceil(4 / 2) + 1
        assert r.headers["connection"] == "close" and seen[-1] == [4, 0]
        for _ in range(3):
            other.enter()  # the other worker is as busy: 4 of 7, not more than ceil(7 / 2) + 1
        r = await client.get("/")
        assert r.headers.get("connection") is None
        for _ in range(3):
            crowd.leave()
        assert (await client.get("/boom")).status_code == 500
        assert board.counts() == [0, 3]  # every request left the count, the failed one too


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs")
def test_clients_that_all_connected_to_one_worker_end_up_on_both(tmp_path: Path, make_log):
    env = {k: v for k, v in os.environ.items() if not k.startswith("DRIFTLOC_")}
    env.update(
        DRIFTLOC_DATABASE_URL=f"sqlite:///{tmp_path / 'fleet.db'}", DRIFTLOC_MODEL_DIR=str(tmp_path / "models"),
        DRIFTLOC_RECOVERY_INTERVAL_S="0",
    )
    clients, uploads = 8, 30
    with running_service(env, workers=2, cwd=tmp_path) as svc:
        key = svc.bootstrap_key()
        assert key, svc.stderr()
        busy, idle = svc.worker_pids()
        os.kill(idle, signal.SIGSTOP)  # while it sleeps, only ``busy`` accepts connections
        try:
            conns = [http.client.HTTPConnection("127.0.0.1", svc.port, timeout=60) for _ in range(clients)]
            for conn in conns:
                conn.connect()
            deadline = time.monotonic() + 10
            while svc.worker_connections()[busy] < clients:
                assert time.monotonic() < deadline, svc.worker_connections()
                time.sleep(0.05)
        finally:
            os.kill(idle, signal.SIGCONT)
        assert svc.worker_connections() == {busy: clients, idle: 0}
        statuses: list[int] = []

        def post(k: int) -> None:
            conn = conns[k]
            for i in range(uploads):
                body = make_log(1000 * k + i).model_dump_json()
                headers = {"Authorization": f"Bearer {key}", "Content-Type": "application/json"}
                conn.request("POST", f"/drifters/bal-{k}/logs", body=body, headers=headers)
                r = conn.getresponse()  # after ``Connection: close`` the next request reconnects
                json.loads(r.read())
                statuses.append(r.status)

        threads = [threading.Thread(target=post, args=(k,)) for k in range(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        held = svc.worker_connections()
        for conn in conns:
            conn.close()
    assert statuses == [201] * (clients * uploads)
    assert sum(held.values()) <= clients and min(held.values()) >= 2, held
