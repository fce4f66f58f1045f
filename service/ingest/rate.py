"""A bound on the uploads of each drifter key: a token bucket per key (``burst`` uploads at once,
one more every ``interval_s`` seconds), checked before an upload is parsed or localized, so a
stolen or broken drifter cannot keep the localization threads busy. A refused upload is answered
429 ``too-many-uploads`` with ``Retry-After`` and kept as a rejected log (an operator can
reprocess it), like any upload refused for its content; a body that is not JSON is only counted.

Admin keys (imports, tools) and the other roles are not bounded here; the buckets are per process
(N replicas allow N times the rate)."""

from __future__ import annotations

import json
import math
import threading
import time
from collections import OrderedDict

from sqlalchemy.orm import Session, sessionmaker

from service.access import Principal
from service.errors import TooManyUploads
from service.ingest.dropped import DROPPED
from service.problems import problem_for
from service.storage.rejected import rejected_path, store_rejected
from service.storage.tables import KeyRole


class UploadRate:
    """Token buckets by key id: each holds at most ``burst`` tokens and gains one every
    ``interval_s`` seconds; an upload takes one. At most ``size`` keys remembered (the least
    recently used dropped: a forgotten key starts full). Thread-safe."""

    def __init__(self, burst: int, interval_s: float, size: int = 100_000) -> None:
        if burst < 1 or interval_s <= 0:
            raise ValueError("an upload rate needs burst >= 1 and interval_s > 0")
        self.burst = burst
        self.interval_s = interval_s
        self.size = size
        self._lock = threading.Lock()
        self._buckets: OrderedDict[str, tuple[float, float]] = OrderedDict()  #: key id -> (tokens, at)

    def take(self, key_id: str) -> float | None:
        """Take a token of ``key_id``'s bucket: ``None`` if there was one, else the seconds until
        there is (nothing taken)."""
        now = time.monotonic()
        with self._lock:
            tokens, at = self._buckets.get(key_id, (float(self.burst), now))
            tokens = min(float(self.burst), tokens + (now - at) / self.interval_s)
            if tokens >= 1.0:
                self._buckets[key_id] = (tokens - 1.0, now)
                wait = None
            else:
                self._buckets[key_id] = (tokens, now)
                wait = (1.0 - tokens) * self.interval_s
            self._buckets.move_to_end(key_id)
            while len(self._buckets) > self.size:
                self._buckets.popitem(last=False)
        return wait


def over_rate(rate: UploadRate | None, principal: Principal | None) -> TooManyUploads | None:
    """The refusal of an upload by ``principal`` past its key's rate (a token taken otherwise);
    ``None`` when it may go on (within the rate, no rate set, or not a drifter key). No I/O."""
    if rate is None or principal is None or principal.role != KeyRole.drifter:
        return None
    wait = rate.take(principal.key_id)
    if wait is None:
        return None
    retry = max(1, math.ceil(wait))
    return TooManyUploads(
        f"this drifter key sent more than {rate.burst} uploads at once or more than one every "
        f"{rate.interval_s:g} s; retry in {retry} s (this upload is kept as a rejected log)",
        headers={"Retry-After": str(retry)}, retry_after_s=retry,
    )


def keep_refused(sessions: sessionmaker[Session], drifter_id: str, raw: bytes, refusal: TooManyUploads) -> TooManyUploads:
    """Keep the refused upload as a rejected log with its problem (its URL added to the problem as
    ``rejected_url``), or count it dropped if it is not JSON; ``refusal`` to raise. Blocking."""
    try:
        text = raw.decode("utf-8")
        json.loads(text)
    except ValueError:
        DROPPED.add("not_json")
        return refusal
    with sessions() as session:
        rejected_id = store_rejected(session, drifter_id, text, problem_for(refusal)[0])
    refusal.extensions["rejected_url"] = rejected_path(rejected_id)
    return refusal
