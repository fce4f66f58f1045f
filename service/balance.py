"""Keep-alive connections spread evenly over the ``serve --workers N`` processes.

The workers share one listening socket, and the kernel hands a new connection to whichever
worker calls ``accept`` first; that worker takes every connection waiting at that moment. A
burst of clients connecting together (a load test, a gateway opening its pool, clients
reconnecting after a restart) can so land on one worker and stay there as long as they keep
their connections alive, while the other workers idle: on 2 cores, 16 clients all on one
worker made 149 uploads/s where an even split makes about 220.

Each worker counts the requests it is serving on a shared *load board* (a small memory-mapped
file in the workers' slot directory, one 64-bit counter per worker, each written only by its
worker). A worker serving more than its share answers with ``Connection: close``; the client
opens a new connection, which the least busy worker (the one waiting in ``accept``) tends to
take. The share is ``ceil(total / N) + slack``, so an even split never closes connections and
a lopsided one is undone after about as many requests as connections moved.
"""

from __future__ import annotations

import math
import mmap
import os
from pathlib import Path

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.slots import WorkerSlot

_WIDTH = 8  #: bytes per counter (int64)


class LoadBoard:
    """The requests in flight in each of ``workers`` processes, shared through the file
    ``path``; this process writes counter ``index`` only (from its event loop thread)."""

    def __init__(self, path: Path, workers: int, index: int, *, slack: int = 1) -> None:
        if not 0 <= index < workers:
            raise ValueError(f"worker {index} of {workers} does not exist")
        self.workers, self.index, self.slack = workers, index, slack
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            if os.fstat(fd).st_size < workers * _WIDTH:
                os.ftruncate(fd, workers * _WIDTH)
            self._map = mmap.mmap(fd, workers * _WIDTH)
        finally:
            os.close(fd)
        self._counts = memoryview(self._map).cast("q")
        self._counts[index] = 0  # a restarted worker starts from nothing in flight

    @classmethod
    def for_slot(cls, slot: WorkerSlot, *, slack: int = 1) -> LoadBoard:
        return cls(slot.directory / "load", slot.workers, slot.index, slack=slack)

    def counts(self) -> list[int]:
        """Requests in flight per worker (a snapshot; other workers may be changing theirs)."""
        return self._counts.tolist()

    def enter(self) -> None:
        self._counts[self.index] += 1

    def leave(self) -> None:
        self._counts[self.index] -= 1

    def crowded(self) -> bool:
        """This worker serves more than its share of all requests in flight."""
        counts = self._counts.tolist()
        return counts[self.index] > math.ceil(max(sum(counts), 0) / self.workers) + self.slack

    def close(self) -> None:
        self._counts.release()
        self._map.close()


class RebalanceMiddleware:
    """Ask the client to reconnect (``Connection: close``) when this worker is
    :meth:`LoadBoard.crowded` as it starts a response."""

    def __init__(self, app: ASGIApp, board: LoadBoard) -> None:
        self.app = app
        self.board = board

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        board = self.board

        async def send_closing(message: Message) -> None:
            if message["type"] == "http.response.start" and board.crowded():
                message = {**message, "headers": [*message.get("headers", ()), (b"connection", b"close")]}
            await send(message)

        board.enter()
        try:
            await self.app(scope, receive, send_closing)
        finally:
            board.leave()
