"""Database plumbing: declarative base with deterministic constraint names, a UTC timestamp
type, engine and session factories, and the few dialect differences the service meets."""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import JSON, DateTime, Dialect, MetaData, create_engine, event, make_url
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DisconnectionError
from sqlalchemy.orm import DeclarativeBase, Session, sessionmaker
from sqlalchemy.pool import StaticPool
from sqlalchemy.sql.dml import Insert
from sqlalchemy.types import TypeDecorator

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

#: JSON on every backend, JSONB on PostgreSQL
JSONType = JSON().with_variant(JSONB(), "postgresql")


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class UTCDateTime(TypeDecorator[datetime]):
    """Timezone-aware UTC datetimes on every backend.

    PostgreSQL stores ``timestamptz``; SQLite has no time zones, so values are stored as naive
    UTC and read back as aware UTC.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r} given to a UTC column")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def utcnow() -> datetime:
    return datetime.now(UTC)


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    # autocommit at the driver level: SQLAlchemy's "begin" event below issues BEGIN itself
    dbapi_conn.isolation_level = None
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA busy_timeout=30000")
    cur.close()


class _WriterQueue:
    """Writers of one SQLite file queue on an ``flock`` of ``<file>-writers.lock`` before they
    take SQLite's write lock, one lock file descriptor per connection (so threads of one
    process exclude each other too); released when the transaction ends.

    Why: a writer that finds SQLite's lock taken sleeps in SQLite's busy handler (1, 2, 5, 10,
    ... 100 ms) however soon the lock is free; with two worker processes a third of the CPU then
    idled (SQLite soak, 2 cores). ``flock`` wakes the next writer as soon as the lock is given
    back."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._fds: dict[int, int] = {}  # id(dbapi connection) -> lock fd
        self._held: set[int] = set()

    def connect(self, dbapi_conn: Any, _record: Any) -> None:
        self._fds[id(dbapi_conn)] = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)

    def close(self, dbapi_conn: Any, _record: Any) -> None:
        fd = self._fds.pop(id(dbapi_conn), None)
        self._held.discard(id(dbapi_conn))
        if fd is not None:
            os.close(fd)

    def begin(self, conn: Any) -> None:
        dbapi_conn = conn.connection.dbapi_connection
        fd = self._fds[id(dbapi_conn)]
        fcntl.flock(fd, fcntl.LOCK_EX)  # blocks this thread only (the GIL is released)
        self._held.add(id(dbapi_conn))
        try:
            _sqlite_begin(conn)
        except BaseException:
            self.release(dbapi_conn)
            raise

    def release(self, dbapi_conn: Any) -> None:
        raw = getattr(dbapi_conn, "dbapi_connection", dbapi_conn)  # the pool's proxy, or the driver's
        if id(raw) in self._held:
            self._held.discard(id(raw))
            fcntl.flock(self._fds[id(raw)], fcntl.LOCK_UN)

    def install(self, engine: Engine) -> None:
        dialect = engine.dialect
        do_commit, do_rollback = dialect.do_commit, dialect.do_rollback

        def commit(dbapi_conn: Any) -> None:
            try:
                do_commit(dbapi_conn)
            finally:
                self.release(dbapi_conn)

        def rollback(dbapi_conn: Any) -> None:
            try:
                do_rollback(dbapi_conn)
            finally:
                self.release(dbapi_conn)

        dialect.do_commit = commit  # type: ignore[method-assign]
        dialect.do_rollback = rollback  # type: ignore[method-assign]
        event.listen(engine, "connect", self.connect)
        event.listen(engine, "close", self.close)
        event.listen(engine, "begin", self.begin)


def _sqlite_begin(conn: Any) -> None:
    # Take the write lock up front: a deferred transaction that reads and then writes fails with
    # SQLITE_BUSY (no retry) when another writer committed in between, whatever the timeout.
    conn.exec_driver_sql("BEGIN IMMEDIATE")


def make_engine(url: str, *, pool_size: int = 8) -> Engine:
    """An engine for ``url``; SQLite gets WAL, foreign keys and immediate transactions."""
    if url.startswith("sqlite"):
        memory = make_url(url).database in (None, "", ":memory:")
        pooling: dict[str, Any] = (
            {"poolclass": StaticPool} if memory  # one connection, or every one is a new db
            else {"pool_size": pool_size, "max_overflow": pool_size}
        )
        engine = create_engine(
            url, connect_args={"check_same_thread": False, "timeout": 30}, **pooling
        )
        event.listen(engine, "connect", _sqlite_pragmas)
        if memory:
            event.listen(engine, "begin", _sqlite_begin)
        else:
            _WriterQueue(f"{make_url(url).database}-writers.lock").install(engine)
        return engine
    engine = create_engine(url, pool_size=pool_size, max_overflow=pool_size)
    _ping_when_idle(engine)
    return engine


#: a pooled connection unused for longer than this (seconds) is pinged when it is checked out
PING_IDLE_S = 1.0


def _ping_when_idle(engine: Engine, idle_s: float = PING_IDLE_S) -> None:
    """Pessimistic disconnect handling for connections that sat idle: a connection back in the
    pool for more than ``idle_s`` is pinged at checkout, and one that fails the ping is replaced
    (``DisconnectionError`` makes the pool retry with a new connection), so a database restart
    while the service was quiet costs no request. A connection in steady use skips the round
    trip (``pool_pre_ping`` would ping every checkout); a restart under load fails the requests
    in flight with 503 + Retry-After, and SQLAlchemy then replaces the whole pool."""

    def checkin(_dbapi_conn: Any, record: Any) -> None:
        record.info["idle_since"] = time.monotonic()

    def checkout(dbapi_conn: Any, record: Any, _proxy: Any) -> None:
        since = record.info.get("idle_since")
        if since is None or time.monotonic() - since <= idle_s:
            return  # new (just connected) or in steady use
        try:
            alive = engine.dialect.do_ping(dbapi_conn)
        except engine.dialect.loaded_dbapi.Error as exc:
            raise DisconnectionError(f"idle connection failed its ping: {exc}") from exc
        if not alive:
            raise DisconnectionError("idle connection failed its ping")

    event.listen(engine, "checkin", checkin)
    event.listen(engine, "checkout", checkout)


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session closed at the end of the block (callers commit explicitly)."""
    session = factory()
    try:
        yield session
    finally:
        session.close()


@contextmanager
def pinned_session(factory: sessionmaker[Session], *, autocommit: bool = False) -> Iterator[Session]:
    """A session whose transactions all run on one pooled connection, held for the block: one
    checkout (and on PostgreSQL one liveness ping) per unit of work instead of one per
    transaction. For work that commits several times in a row, like an upload.

    ``autocommit``: every statement is its own transaction (no ``BEGIN``/``COMMIT`` round
    trips; ``commit()`` and ``rollback()`` do nothing). Only for work whose every write is one
    statement, like the upload path on PostgreSQL (:mod:`service.ingest`)."""
    engine = factory.kw["bind"]
    with engine.connect() as conn:
        if autocommit:
            conn.execution_options(isolation_level="AUTOCOMMIT")  # reset when it goes back to the pool
        with factory(bind=conn) as session:
            yield session


#: the ``INSERT`` constructor of each supported backend (with ``on_conflict_do_nothing``)
DIALECT_INSERTS = {"postgresql": postgresql.insert, "sqlite": sqlite.insert}


def dialect_insert(session: Session, table: Any) -> Insert:
    """``INSERT`` for the session's backend, with ``on_conflict_do_nothing`` available."""
    name = session.get_bind().dialect.name
    if name not in DIALECT_INSERTS:
        raise NotImplementedError(f"unsupported database backend {name!r}")
    return DIALECT_INSERTS[name](table)
