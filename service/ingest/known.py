"""The drifters a process knows to be stored: an upload of one of them skips the statement that
adds its drifter row (one round trip less per upload). A drifter is known once an upload of it
ran that statement or found it stored; a log inserted for a drifter that is not stored after all
(a database restored from a backup under a running process) fails its foreign key, and the upload
forgets the drifter and adds it again."""

from __future__ import annotations

import threading
from collections import OrderedDict


class KnownDrifters:
    """At most ``size`` drifter ids (the least recently added forgotten first). Thread-safe."""

    def __init__(self, size: int = 100_000) -> None:
        self.size = size
        self._ids: OrderedDict[str, None] = OrderedDict()
        self._lock = threading.Lock()

    def __contains__(self, drifter_id: object) -> bool:
        return drifter_id in self._ids  # a dict lookup is atomic

    def add(self, drifter_id: str) -> None:
        if drifter_id in self._ids:
            return
        with self._lock:
            self._ids[drifter_id] = None
            while len(self._ids) > self.size:
                self._ids.popitem(last=False)

    def discard(self, drifter_id: str) -> None:
        with self._lock:
            self._ids.pop(drifter_id, None)

    def __len__(self) -> int:
        return len(self._ids)
