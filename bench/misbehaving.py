"""A misbehaving client for the soak of ``bench/service_load.py --soak --misbehave``: beside the
honest drifters it sends, without pause and from other loopback addresses (127.0.0.2 and
127.0.0.3, so that the server's 401 limit per address meets it and not the honest clients):

* requests with unknown keys (a new random well-formed key each time) at a high rate;
* oversized bodies (over ``DRIFTLOC_MAX_BODY_BYTES``, declared by ``Content-Length``) and
  malformed ones (not JSON; JSON with invalid fields) under a valid drifter key of its own;
* duplicate storms: the same new log posted by many concurrent requests at once, round after
  round.

It counts its answers by status; the honest clients' latency, errors and lost logs are what the
soak reports beside them."""

from __future__ import annotations

import asyncio
import json
import os
import secrets
import time
from collections import Counter
from typing import Any

import aiohttp

#: where the misbehaving client connects from (any 127/8 address is loopback on Linux): its
#: unknown keys from one address, its other misbehaviour (under a valid key) from another, so that
#: the 401 limit met by the first does not shield the service from the second
KEY_GUESSER_ADDRESS = "127.0.0.2"
ROGUE_ADDRESS = "127.0.0.3"
ROGUE_DRIFTER = "rogue-drifter"
STORM = 8  #: concurrent copies of one log in a duplicate storm


#: the misbehaviours, as ``--misbehave-only`` names them
KINDS = ("unknown_key", "oversized", "malformed", "duplicate")


def run(
    base: str, key: str, doc: dict[str, Any], max_body: int, seconds: float, kinds: tuple[str, ...] = KINDS,
    niceness: int = 19,
) -> dict[str, Any]:
    """:func:`misbehave` in an event loop of its own: what a process of its own runs, so that the
    misbehaving client's own work (2 MB bodies to send, storms to gather) does not delay the
    honest clients' event loop and count as the service's latency. The process runs at CPU
    priority ``niceness`` (19, the lowest, by default): on a shared machine the figures are then
    the server's cost of refusing it, not the cores the client's own work takes."""
    os.setpriority(os.PRIO_PROCESS, 0, niceness)
    cpu0 = time.process_time()
    result = asyncio.run(misbehave(base, key, doc, max_body, seconds, kinds))
    # the machine's CPU the misbehaving client took itself (on one host it is taken from the service)
    return result | {"cpu_s": round(time.process_time() - cpu0, 1)}


async def misbehave(
    base: str, key: str, doc: dict[str, Any], max_body: int, seconds: float, kinds: tuple[str, ...] = KINDS
) -> dict[str, Any]:
    """Run the misbehaviours ``kinds`` (default: all) for ``seconds``; its answers counted by kind
    and status."""
    deadline = time.perf_counter() + seconds
    counts: dict[str, Counter[str]] = {k: Counter() for k in KINDS}
    url = f"{base}/drifters/{ROGUE_DRIFTER}/logs"
    json_headers = {"Content-Type": "application/json"}
    own = {**json_headers, "Authorization": f"Bearer {key}"}

    async def post(http: aiohttp.ClientSession, kind: str, data: bytes, headers: dict[str, str]) -> None:
        try:
            async with http.post(url, data=data, headers=headers) as r:
                await r.read()
                counts[kind][str(r.status)] += 1
        except (aiohttp.ClientError, TimeoutError):  # e.g. the server closed on a 413 mid-body
            counts[kind]["closed"] += 1

    async def unknown_keys(http: aiohttp.ClientSession) -> None:
        body = json.dumps(doc).encode()
        while time.perf_counter() < deadline:
            bogus = f"dlk_{secrets.token_hex(6)}_{secrets.token_urlsafe(32)}"
            await post(http, "unknown_key", body, {**json_headers, "Authorization": f"Bearer {bogus}"})

    async def oversized(http: aiohttp.ClientSession) -> None:
        big = b'{"pad": "' + b"x" * max_body + b'"}'
        while time.perf_counter() < deadline:
            await post(http, "oversized", big, own)

    async def malformed(http: aiohttp.ClientSession) -> None:
        bodies = [b"this is not json", json.dumps({**doc, "depth_m": -5.0}).encode(), b'{"log_id": ']
        k = 0
        while time.perf_counter() < deadline:
            await post(http, "malformed", bodies[k % len(bodies)], own)
            k += 1

    async def duplicates(http: aiohttp.ClientSession) -> None:
        round_ = 0
        while time.perf_counter() < deadline:
            body = json.dumps({**doc, "log_id": f"storm-{secrets.token_hex(4)}-{round_}"}).encode()
            await asyncio.gather(*(post(http, "duplicate", body, own) for _ in range(STORM)))
            round_ += 1

    def session(address: str) -> aiohttp.ClientSession:
        connector = aiohttp.TCPConnector(limit=STORM + 8, force_close=True, local_addr=(address, 0))
        return aiohttp.ClientSession(connector=connector, timeout=aiohttp.ClientTimeout(total=60.0))

    async with session(KEY_GUESSER_ADDRESS) as guesser, session(ROGUE_ADDRESS) as rogue:
        tasks = {
            "unknown_key": [unknown_keys(guesser), unknown_keys(guesser)],
            "oversized": [oversized(rogue)],
            "malformed": [malformed(rogue)],
            "duplicate": [duplicates(rogue)],
        }
        await asyncio.gather(*(task for kind in KINDS for task in tasks[kind] if kind in kinds))
        for kind in KINDS:  # coroutines of the kinds left out: closed without running
            if kind not in kinds:
                for task in tasks[kind]:
                    task.close()
    return {kind: dict(sorted(c.items())) for kind, c in counts.items()} | {
        "requests": sum(sum(c.values()) for c in counts.values())
    }
