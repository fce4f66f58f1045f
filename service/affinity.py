"""CPU affinity of the API's worker processes: with ``serve --workers N``, each worker may be
pinned to its own share of the CPUs.

Why: a localization walks a few MB of per-model arrays and per-thread buffers (on the sample,
about 4 MB: the size of a core's L2 cache). Left to the scheduler, a worker's threads move
between cores and two workers' working sets evict each other; pinned, each worker keeps its
own core's cache warm. Measured on 2 cores with 2 workers (``bench/service_load.py``,
PostgreSQL, pinned and unpinned runs taking turns, keep-alive clients spread evenly by
:mod:`service.balance`): 205 / 174 / 175 against 182 / 151 / 145 uploads/s.

Each worker's share follows its slot (:mod:`service.slots`), so a worker that uvicorn restarts
after a crash gets the CPUs its predecessor had.
"""

from __future__ import annotations

import logging
import os

from service.slots import WorkerSlot

log = logging.getLogger(__name__)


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


def pin_worker(slot: WorkerSlot) -> set[int] | None:
    """Pin this worker process to the share of the available CPUs of its ``slot``; the CPUs,
    or ``None`` when not pinned (more workers than CPUs)."""
    cpus = available_cpus()
    if slot.workers > len(cpus):
        return None
    mine = share(cpus, slot.index, slot.workers)
    os.sched_setaffinity(0, mine)
    log.info("worker %d of %d pinned to CPUs %s", slot.index, slot.workers, sorted(mine))
    return mine
