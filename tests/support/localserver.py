"""Run the service on loopback in a subprocess and a scratch database, for the benchmark and
the tests that need a real server (not part of serving)."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx
from sqlalchemy import create_engine, make_url, text


def free_port() -> int:
    """A free port on 127.0.0.1: the first free one of ``DRIFTLOC_TEST_PORTS`` (``LOW-HIGH``,
    for machines where each user keeps to a range) when set, else one the kernel picks."""
    span = os.environ.get("DRIFTLOC_TEST_PORTS")
    candidates = [0]
    if span:
        low, _, high = span.partition("-")
        candidates = list(range(int(low), int(high or low) + 1))
    for port in candidates:
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return int(s.getsockname()[1])
    raise RuntimeError(f"no free port in DRIFTLOC_TEST_PORTS={span}")


@contextmanager
def scratch_database(server_url: str | None, sqlite_dir: Path, template: str | None = None) -> Iterator[str]:
    """The URL of a new database, removed afterwards: a uniquely named database on the
    PostgreSQL server of ``server_url``, or (``server_url`` not PostgreSQL) a SQLite file in
    ``sqlite_dir``. Empty, or a copy of ``template`` (the URL of another scratch database of the
    same backend, with no open connection: ``CREATE DATABASE ... TEMPLATE`` on PostgreSQL, a
    copy of the file on SQLite)."""
    if not server_url or not server_url.startswith("postgresql"):
        path = sqlite_dir / f"driftloc-{uuid.uuid4().hex[:8]}.db"
        if template is not None:
            shutil.copyfile(make_url(template).database, path)
        yield f"sqlite:///{path}"
        return
    name = f"driftloc_scratch_{uuid.uuid4().hex[:12]}"
    copy = "" if template is None else f' TEMPLATE "{make_url(template).database}"'
    admin = create_engine(server_url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"{copy}'))
        yield make_url(server_url).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


#: the line of a first start's message naming the file of the admin key
_ADMIN_KEY_FILE = re.compile(r"created an admin API key \(id [0-9a-f]{12}\)\. It is in\s+(\S+)\s")


@dataclass(frozen=True)
class LocalService:
    base_url: str
    pid: int
    stderr_path: Path  #: the server's standard error (its log), kept in a file

    def cpu_seconds(self) -> float:
        """CPU time (user + system) used so far by the server and its worker processes."""
        return _tree_cpu(self.pid)

    def rss_bytes(self) -> int:
        """Resident memory of the server and its worker processes now."""
        return _tree_rss(self.pid)

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    @property
    def port(self) -> int:
        return int(self.base_url.rsplit(":", 1)[1])

    def worker_pids(self) -> list[int]:
        """The uvicorn worker processes serving requests (not multiprocessing's helpers); just
        the server itself when it runs one worker."""
        workers = [p for p in _children(self.pid) if b"spawn_main" in _cmdline(p)]
        return workers or [self.pid]

    def worker_connections(self) -> dict[int, int]:
        """Established client connections to the service's port held by each worker process."""
        held = {pid: _socket_inodes(pid) for pid in self.worker_pids()}
        established = _established_inodes(self.port)
        return {pid: len(inodes & established) for pid, inodes in held.items()}

    def bootstrap_key(self) -> str | None:
        """The admin key a first start created (embedded default), read from the file it
        named, if it did."""
        m = _ADMIN_KEY_FILE.search(self.stderr())
        return Path(m.group(1)).read_text().strip() if m else None


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _socket_inodes(pid: int) -> set[int]:
    """Inodes of the sockets process ``pid`` has open."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            target = os.readlink(fd)
            if target.startswith("socket:["):
                inodes.add(int(target[8:-1]))
    return inodes


def _established_inodes(port: int) -> set[int]:
    """Inodes of the established IPv4 TCP sockets whose local port is ``port``."""
    inodes = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        if int(fields[1].rsplit(":", 1)[1], 16) == port and fields[3] == "01":  # TCP_ESTABLISHED
            inodes.add(int(fields[9]))
    return inodes


def process_cpu_seconds(pid: int) -> float | None:
    """CPU time (user + system) used so far by process ``pid`` itself; ``None`` if it is gone
    (or its /proc entry is unreadable)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime


def _tree_cpu(pid: int) -> float:
    own = process_cpu_seconds(pid)
    if own is None:
        return 0.0
    return own + sum(_tree_cpu(c) for c in _children(pid))


def _tree_rss(pid: int) -> int:
    try:
        pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return 0
    return pages * os.sysconf("SC_PAGE_SIZE") + sum(_tree_rss(c) for c in _children(pid))


@contextmanager
def running_service(
    env: Mapping[str, str], *, workers: int = 1, cwd: Path | None = None,
    timeout_s: float = 90.0, args: Sequence[str] = (),
) -> Iterator[LocalService]:
    """``driftloc-service serve`` on 127.0.0.1 at a free port with environment ``env`` (and
    ``args``, more options of ``serve``); yields it once ``/readyz`` answers 200, and stops it
    afterwards."""
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    log_dir = Path(tempfile.mkdtemp(prefix="driftloc-server-"))
    stderr_path = log_dir / "stderr.log"
    with stderr_path.open("wb") as err_file:  # a file, not a pipe nobody reads: it never fills up
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port",
             str(port), "--workers", str(workers), "--no-access-log", "--log-level", "warning", *args],
            env=dict(env), cwd=cwd, stdout=subprocess.DEVNULL, stderr=err_file,
        )
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                err = stderr_path.read_text(errors="replace")
                raise RuntimeError(f"the service exited with {proc.returncode}: {err[-3000:]}")
            try:
                if httpx.get(f"{base}/readyz", timeout=2.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise TimeoutError(f"the service was not ready within {timeout_s:g} s")
            time.sleep(0.2)
        yield LocalService(base_url=base, pid=proc.pid, stderr_path=stderr_path)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        shutil.rmtree(log_dir, ignore_errors=True)
