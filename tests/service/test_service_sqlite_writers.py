"""SQLite writers queue on a lock file before SQLite's own write lock: a second writer waits
for the first and goes on as soon as it commits or rolls back (also when a connection goes
back to the pool mid-transaction), from another thread or another process."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

from sqlalchemy import text

from service.db import make_engine


def _engine(path: Path):
    engine = make_engine(f"sqlite:///{path}", pool_size=2)
    with engine.begin() as conn:
        conn.execute(text("CREATE TABLE IF NOT EXISTS t (k INTEGER)"))
    return engine


def _second_writer(engine, done: threading.Event) -> threading.Thread:
    def write() -> None:
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO t VALUES (2)"))
        done.set()

    thread = threading.Thread(target=write)
    thread.start()
    return thread


def test_a_second_writer_waits_for_the_first_to_commit(tmp_path: Path):
    engine = _engine(tmp_path / "fleet.db")
    try:
        done = threading.Event()
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO t VALUES (1)"))
            thread = _second_writer(engine, done)
            assert not done.wait(0.3)  # queued behind the open transaction
        assert done.wait(5.0)  # and through as soon as it committed
        thread.join()
        with engine.connect() as conn:
            assert conn.execute(text("SELECT k FROM t ORDER BY k")).scalars().all() == [1, 2]
        assert (tmp_path / "fleet.db-writers.lock").exists()
    finally:
        engine.dispose()


def test_a_rolled_back_or_abandoned_transaction_frees_the_queue(tmp_path: Path):
    engine = _engine(tmp_path / "fleet.db")
    try:
        conn = engine.connect()
        conn.begin()
        conn.execute(text("INSERT INTO t VALUES (1)"))
        conn.rollback()
        done = threading.Event()
        _second_writer(engine, done).join(5.0)
        assert done.is_set()

        conn.begin()
        conn.execute(text("INSERT INTO t VALUES (3)"))
        done.clear()
        thread = _second_writer(engine, done)
        assert not done.wait(0.3)
        conn.close()  # back to the pool mid-transaction: the pool rolls it back
        assert done.wait(5.0)
        thread.join()
    finally:
        engine.dispose()


def test_a_writer_in_another_process_waits_too(tmp_path: Path):
    db = tmp_path / "fleet.db"
    engine = _engine(db)
    script = (
        "import sys, time; from sqlalchemy import text; from service.db import make_engine\n"
        f"e = make_engine({f'sqlite:///{db}'!r})\n"
        "print('ready', flush=True)\n"
        "t0 = time.monotonic()\n"
        "with e.begin() as c: c.execute(text('INSERT INTO t VALUES (9)'))\n"
        "print(time.monotonic() - t0)\n"
    )
    try:
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO t VALUES (1)"))
            other = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
            assert other.stdout is not None and other.stdout.readline() == "ready\n"  # about to write
            time.sleep(1.0)  # it queues meanwhile
        out, _ = other.communicate(timeout=30)
        assert other.returncode == 0
        assert float(out) > 0.5  # it waited for this transaction
    finally:
        engine.dispose()


def test_the_queue_lock_is_held_exactly_while_a_transaction_is_open(tmp_path: Path):
    import fcntl
    import os

    engine = _engine(tmp_path / "fleet.db")
    fd = os.open(tmp_path / "fleet.db-writers.lock", os.O_RDWR)

    def free() -> bool:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        fcntl.flock(fd, fcntl.LOCK_UN)
        return True

    try:
        assert free()
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO t VALUES (1)"))
            assert not free()
        assert free()
        with engine.connect() as conn:  # a read is a transaction too (BEGIN IMMEDIATE)
            conn.execute(text("SELECT 1"))
            assert not free()
        assert free()
    finally:
        os.close(fd)
        engine.dispose()
