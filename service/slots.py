"""Which of the ``serve --workers N`` processes this one is: a slot index ``0 .. N-1`` held
through a lock file for the life of the process.

The workers of one supervisor share a directory named after it
(``$TMPDIR/driftloc-workers-<supervisor pid>``). A worker takes the first free one of the N
lock files there; uvicorn restarts a crashed worker, and the new process finds its
predecessor's lock released and takes the same slot. The slot picks the worker's CPU share
(:mod:`service.affinity`) and its counter on the shared load board (:mod:`service.balance`).
"""

from __future__ import annotations

import fcntl
import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorkerSlot:
    index: int  #: 0 .. workers - 1
    workers: int  #: worker processes of the supervisor
    directory: Path  #: the supervisor's slot directory (lock files, load board)


#: the slot lock files this process holds (module state: one slot per serving process)
_held: list[IO[bytes]] = []
_mine: dict[tuple[Path, int], WorkerSlot] = {}


def slot_directory(group: str | None = None) -> Path:
    """The slot directory of the workers of supervisor ``group`` (default: this process's
    parent, the uvicorn supervisor)."""
    return Path(tempfile.gettempdir()) / f"driftloc-workers-{group or os.getppid()}"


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


def worker_slot(workers: int, *, group: str | None = None) -> WorkerSlot | None:
    """This worker's slot among ``workers`` (claimed at the first call, the same one after);
    ``None`` for a single worker or when every slot is held (then this worker neither pins
    nor balances)."""
    if workers < 2:
        return None
    directory = slot_directory(group)
    key = (directory, workers)
    if key not in _mine:
        index = claim_slot(directory, workers)
        if index is None:
            log.warning("no free worker slot in %s", directory)
            return None
        _mine[key] = WorkerSlot(index, workers, directory)
    return _mine[key]
