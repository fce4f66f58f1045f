"""A bound on refused authentications per client: past ``limit`` 401 answers to one client within
``window_s`` seconds, its requests to protected paths are answered 429 (with ``Retry-After``)
before their key is looked at, so guessing keys, or a misconfigured drifter retrying with a wrong
one, cannot make every request cost a database lookup.

The client is the request's address (behind a reverse proxy, the address the proxy forwarded:
uvicorn's ``--forwarded-allow-ips``), and also the key it presents when that key's id
authenticated in this process before: a client whose key works is not locked out by other
clients' failures at its address (one NAT, one proxy whose address is not trusted), and whoever
learns a key id cannot lock that key out from elsewhere (its failures count at its own address)."""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict

from service.errors import TooManyFailures


class FailureLimiter:
    """Counts 401s per client (:meth:`client`) in fixed windows of ``window_s`` seconds
    (``limit``: the most per window; at most ``size`` clients remembered, least recently failing
    dropped first, and as many key ids that authenticated). Thread-safe."""

    def __init__(self, limit: int, window_s: float, size: int = 100_000) -> None:
        self.limit = limit
        self.window_s = window_s
        self.size = size
        self._lock = threading.Lock()
        self._windows: OrderedDict[str, tuple[float, int]] = OrderedDict()  #: client -> (window end, count)
        self._known: OrderedDict[str, None] = OrderedDict()  #: key ids that authenticated

    def client(self, address: str, key_id: str | None) -> str:
        """Whose failures a request counts against: ``key:<id>@<address>`` when the key id it
        presents (``key_id``, ``None`` without a well-formed key) authenticated here before, else
        ``address:<address>``."""
        if key_id is not None:
            with self._lock:
                if key_id in self._known:
                    return f"key:{key_id}@{address}"
        return f"address:{address}"

    def succeeded(self, key_id: str) -> None:
        """Remember that ``key_id`` authenticated: its requests count against the key from now on."""
        with self._lock:
            self._known[key_id] = None
            self._known.move_to_end(key_id)
            while len(self._known) > self.size:
                self._known.popitem(last=False)

    def check(self, address: str) -> None:
        """:class:`TooManyFailures` if the client ``address`` (:meth:`client`) used up its
        failures of this window."""
        now = time.monotonic()
        with self._lock:
            entry = self._windows.get(address)
            if entry is None or entry[0] <= now or entry[1] < self.limit:
                return
            retry = max(1, math.ceil(entry[0] - now))
        raise TooManyFailures(
            f"too many requests with a missing or invalid API key from this client (more than {self.limit} "
            f"in {self.window_s:g} s); retry in {retry} s",
            headers={"Retry-After": str(retry)},
        )

    def failed(self, address: str) -> None:
        """Count one 401 answered to the client ``address`` (:meth:`client`)."""
        now = time.monotonic()
        with self._lock:
            end, count = self._windows.get(address, (0.0, 0))
            self._windows[address] = (end, count + 1) if end > now else (now + self.window_s, 1)
            self._windows.move_to_end(address)
            while len(self._windows) > self.size:
                self._windows.popitem(last=False)
