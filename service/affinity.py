"""CPU affinity of the API's worker processes: with ``serve --workers N``, each worker may be
pinned to its own share of the CPUs.

Why: a localization walks a few MB of per-model arrays and per-thread buffers (on the sample,
about 4 MB: the size of a core's L2 cache). Left to the scheduler, a worker's threads move
between cores and two workers' working sets evict each other; pinned, each worker keeps its
own core's cache warm. Measured on 2 cores with 2 workers (``bench/service_load.py``,
PostgreSQL, pinned and unpinned runs taking turns): 175 / 123 / 207 against 106 / 96 / 121
uploads/s, server CPU per upload 7.5-9.1 against 9.2-11.5 ms.

A worker finds its index by taking the first free slot of a set of lock files (one per
worker, in a directory named after the supervising process): the lock is held for the
worker's life, so a worker that uvicorn restarts after a crash takes the slot (and CPUs) its
predecessor left.
"""

from __future__ import annotations

import fcntl
import logging
import os
import tempfile
from pathlib import Path
from typing import IO

log = logging.getLogger(__name__)

#: the slot lock of this process, held while it lives (module state: one per process)
_held: list[IO[bytes]] = []


def available_cpus() -> list[int]:
    """The CPUs this process may run on, in order."""
    return sorted(os.sched_getaffinity(0))


def share(cpus: list[int], index: int, parts: int) -> set[int]:
    """The ``index``-th of ``parts`` equal, disjoint shares of ``cpus`` (the remainder goes to
    the first shares); every share is non-empty when ``parts <= len(cpus)``."""
    if not 0 <= index < parts:
        raise ValueError(f"share {index} of {parts} does not exist")
    if parts > len(cpus):
        raise ValueError(f"{parts} shares of {len(cpus)} CPUs would leave some empty")
    base, extra = divmod(len(cpus), parts)
    start = index * base + min(index, extra)
    return set(cpus[start : start + base + (1 if index < extra else 0)])


def claim_slot(directory: Path, slots: int) -> int | None:
    """Take the first free one of ``slots`` lock files in ``directory`` and hold it for the
    life of the process; its index, or ``None`` if all are held."""
    directory.mkdir(parents=True, exist_ok=True)
    for index in range(slots):
        f = (directory / f"worker-{index}.lock").open("ab")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held.append(f)
        return index
    return None


def pin_worker(workers: int, *, group: str | None = None) -> set[int] | None:
    """Pin this worker process (one of ``workers`` started by the same supervisor) to its
    share of the available CPUs; the CPUs, or ``None`` when not pinned (one worker, more
    workers than CPUs, or no free slot)."""
    cpus = available_cpus()
    if workers < 2 or workers > len(cpus):
        return None
    directory = Path(tempfile.gettempdir()) / f"driftloc-workers-{group or os.getppid()}"
    index = claim_slot(directory, workers)
    if index is None:
        log.warning("no free worker slot in %s: this worker is not pinned", directory)
        return None
    mine = share(cpus, index, workers)
    os.sched_setaffinity(0, mine)
    log.info("worker %d of %d pinned to CPUs %s", index, workers, sorted(mine))
    return mine
