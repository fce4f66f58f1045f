"""Run the service on loopback in a subprocess and a scratch database, for the benchmark and
the tests that need a real server (not part of serving)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx
from sqlalchemy import create_engine, make_url, text


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def scratch_database(server_url: str | None, sqlite_dir: Path) -> Iterator[str]:
    """The URL of a new, empty database, removed afterwards: a uniquely named database on the
    PostgreSQL server of ``server_url``, or (``server_url`` not PostgreSQL) a SQLite file in
    ``sqlite_dir``."""
    if not server_url or not server_url.startswith("postgresql"):
        yield f"sqlite:///{sqlite_dir / f'driftloc-{uuid.uuid4().hex[:8]}.db'}"
        return
    name = f"driftloc_scratch_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server_url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        yield make_url(server_url).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@dataclass(frozen=True)
class LocalService:
    base_url: str
    pid: int

    def cpu_seconds(self) -> float:
        """CPU time (user + system) used so far by the server and its worker processes."""
        return _tree_cpu(self.pid)


def _tree_cpu(pid: int) -> float:
    tick = os.sysconf("SC_CLK_TCK")
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return 0.0
    own = (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return own + sum(_tree_cpu(int(c)) for c in children)


@contextmanager
def running_service(
    env: Mapping[str, str], *, workers: int = 1, cwd: Path | None = None,
    timeout_s: float = 90.0,
) -> Iterator[LocalService]:
    """``driftloc-service serve`` on 127.0.0.1 at a free port with environment ``env``; yields
    it once ``/readyz`` answers 200, and stops it afterwards."""
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port",
         str(port), "--workers", str(workers), "--no-access-log", "--log-level", "warning"],
        env=dict(env), cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
                raise RuntimeError(f"the service exited with {proc.returncode}: {err[-3000:]}")
            try:
                if httpx.get(f"{base}/readyz", timeout=2.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise TimeoutError(f"the service was not ready within {timeout_s:g} s")
            time.sleep(0.2)
        yield LocalService(base_url=base, pid=proc.pid)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
