"""Engines and sessions: SQLite's and PostgreSQL's connection set-up, the sessions that write and
those that only read, and the few dialect differences the service meets."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import create_engine, event, make_url
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DisconnectionError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import StaticPool
from sqlalchemy.sql.dml import Insert


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    # autocommit at the driver level: SQLAlchemy's "begin" event below issues BEGIN itself
    dbapi_conn.isolation_level = None
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")  # readers never block the writer, nor it them
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
    cur.close()


#: how long (ms) a writer waits for SQLite's write lock before the database counts as busy
SQLITE_BUSY_TIMEOUT_MS = 30_000

#: execution option of an engine (:func:`read_only`) whose transactions only read
READ_ONLY = "driftloc_read_only"


class WriteInReadTransaction(RuntimeError):
    """A statement that writes, run in a transaction of a read-only session (a bug: writes go
    through the sessions of :func:`make_sessionmaker`)."""


def _sqlite_begin(conn: Any) -> None:
    """Begin a transaction on SQLite: ``BEGIN IMMEDIATE`` for a write transaction, which takes
    the write lock up front (a deferred transaction that reads and then writes fails with
    SQLITE_BUSY, without waiting, when another writer committed in between); plain ``BEGIN``
    for a read-only one (WAL: it reads a snapshot and never takes the write lock). Sent on the
    driver's connection: a statement through SQLAlchemy's execution path cost more than the
    ``BEGIN`` itself, twice per upload."""
    conn.connection.driver_connection.execute(
        "BEGIN" if conn.get_execution_options().get(READ_ONLY) else "BEGIN IMMEDIATE"
    )


def _refuse_writes(conn: Any, _cursor: Any, statement: str, _params: Any, context: Any, _many: bool) -> None:
    if context is not None and conn.get_execution_options().get(READ_ONLY) and (
        context.isinsert or context.isupdate or context.isdelete
    ):
        raise WriteInReadTransaction(f"a write in a read-only transaction: {statement[:80]}")


def make_engine(url: str, *, pool_size: int = 8) -> Engine:
    """An engine for ``url``. SQLite gets WAL, foreign keys, a busy timeout and ``BEGIN
    IMMEDIATE`` for write transactions (:func:`_sqlite_begin`); PostgreSQL pings connections
    that sat idle. On both, a statement that writes through a :func:`read_only` engine raises
    :class:`WriteInReadTransaction`."""
    if url.startswith("sqlite"):
        memory = make_url(url).database in (None, "", ":memory:")
        pooling: dict[str, Any] = (
            {"poolclass": StaticPool} if memory  # one connection, or every one is a new db
            else {"pool_size": pool_size, "max_overflow": pool_size}
        )
        engine = create_engine(
            url, connect_args={"check_same_thread": False, "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000}, **pooling
        )
        event.listen(engine, "connect", _sqlite_pragmas)
        event.listen(engine, "begin", _sqlite_begin)
    else:
        engine = create_engine(url, pool_size=pool_size, max_overflow=pool_size)
        _ping_when_idle(engine)
    event.listen(engine, "before_cursor_execute", _refuse_writes)
    return engine


def read_only(engine: Engine) -> Engine:
    """``engine`` for transactions that only read: on SQLite they begin deferred, so they never
    wait for (or hold) the write lock; a write through it raises
    :class:`WriteInReadTransaction`. Shares the engine's pool."""
    return engine.execution_options(**{READ_ONLY: True})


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
    """Sessions for work that writes (on SQLite each transaction takes the write lock at once)."""
    return sessionmaker(engine, expire_on_commit=False)


def make_read_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions for work that only reads (:func:`read_only`): the API's ``GET`` routes, key
    lookups, readiness."""
    return sessionmaker(read_only(engine), expire_on_commit=False)


@contextmanager
def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session closed at the end of the block (callers commit explicitly)."""
    session = factory()
    try:
        yield session
    finally:
        session.close()


@contextmanager
def pinned_session(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session whose transactions all run on one pooled connection, held for the block: one
    checkout (and on PostgreSQL at most one liveness ping) per unit of work instead of one per
    transaction. For work that commits several times in a row, like an upload."""
    engine = factory.kw["bind"]
    with engine.connect() as conn, factory(bind=conn) as session:
        yield session


#: the ``INSERT`` constructor of each supported backend (with ``on_conflict_do_nothing``)
DIALECT_INSERTS = {"postgresql": postgresql.insert, "sqlite": sqlite.insert}


def dialect_insert(session: Session, table: Any) -> Insert:
    """``INSERT`` for the session's backend, with ``on_conflict_do_nothing`` available."""
    name = session.get_bind().dialect.name
    if name not in DIALECT_INSERTS:
        raise NotImplementedError(f"unsupported database backend {name!r}")
    return DIALECT_INSERTS[name](table)
