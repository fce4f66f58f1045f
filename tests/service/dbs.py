"""Throwaway databases for the service tests: a temp SQLite file, or a uniquely named
PostgreSQL database on the server named by ``DRIFTLOC_TEST_DATABASE_URL`` (dropped after)."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import create_engine, make_url, text

TEST_URL_ENV = "DRIFTLOC_TEST_DATABASE_URL"


def backend() -> str:
    url = os.environ.get(TEST_URL_ENV)
    return "postgresql" if url and url.startswith("postgresql") else "sqlite"


@contextmanager
def fresh_database(tmp_dir: Path) -> Iterator[str]:
    """Yield the URL of an empty database of the selected backend; remove it afterwards."""
    server = os.environ.get(TEST_URL_ENV)
    if not server or not server.startswith("postgresql"):
        yield f"sqlite:///{tmp_dir / f'service-{uuid.uuid4().hex[:8]}.db'}"
        return
    name = f"driftloc_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        yield make_url(server).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()
