"""The objects every front door of the service shares in one process: settings, the database
engine and its sessions, the model registry with its cache of loaded models, the API key store
and the options of the ingest pipeline. The HTTP app, the zenoh gateway and the job worker each
make one :class:`Services` with :func:`make_services` and call :meth:`Services.upload` for an
upload."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import threading
from dataclasses import dataclass, field

import anyio
from anyio import CapacityLimiter
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from service.access import UPLOAD_ROLES, Principal, authorize
from service.errors import LogInProgress
from service.ingest.pipeline import (
    IngestOptions,
    IngestResult,
    ingest_upload,
    reprocess_failed,
    reprocess_rejected,
)
from service.ingest.rate import UploadRate, keep_refused, over_rate
from service.settings import Settings
from service.storage.engine import make_engine, make_read_sessionmaker, make_sessionmaker, pinned_session
from service.storage.keys import KeyStore
from service.storage.logs import get_log_row
from service.storage.modelcache import ModelCache
from service.storage.registry import ModelRegistry
from service.storage.rejected import get_rejected


@dataclass(eq=False)
class _Twin:
    """An upload being handled, for byte-identical copies of it to wait on."""

    done: anyio.Event = field(default_factory=anyio.Event)
    result: IngestResult | None = None  #: its answer, once stored


class _Twins:
    """The uploads this process is handling, by (drifter id, sha256 of the body): a duplicate
    storm (a drifter retrying before its first try was answered, many copies at once) costs one
    ingest and one localization, and the copies wait on the event loop. Used from the event loop
    only (no lock); an entry lives as long as its request."""

    def __init__(self) -> None:
        self._running: dict[tuple[str, bytes], _Twin] = {}

    def get(self, key: tuple[str, bytes]) -> _Twin | None:
        return self._running.get(key)

    def lead(self, key: tuple[str, bytes]) -> _Twin:
        twin = self._running[key] = _Twin()
        return twin

    def release(self, key: tuple[str, bytes]) -> None:
        self._running.pop(key).done.set()

    def __len__(self) -> int:
        return len(self._running)


@dataclass(frozen=True, eq=False)
class Services:
    """Everything a request, an upload or a job needs, made once per process by
    :func:`make_services`."""

    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]  #: for work that writes
    readers: sessionmaker[Session]  #: for work that only reads (never takes SQLite's write lock)
    registry: ModelRegistry
    limiter: CapacityLimiter  #: bounds the worker threads running ingest
    ingest_options: IngestOptions
    keys: KeyStore
    #: the HTTP uploads in progress, for their byte-identical duplicates (:meth:`upload_async`)
    twins: _Twins = field(default_factory=_Twins)
    #: the upload rate of each drifter key (``None``: unbounded)
    upload_rate: UploadRate | None = None

    def upload(
        self,
        drifter_id: str,
        raw: bytes,
        *,
        principal: Principal | None = None,
        api_key: str | None = None,
        options: IngestOptions | None = None,
    ) -> IngestResult:
        """:func:`service.ingest.pipeline.ingest_upload` with this process's registry, limits and
        options, in a session pinned to one connection: what every gateway calls (HTTP with the
        caller its middleware authenticated, zenoh with the key the upload carried, looked up
        through the same cached :class:`~service.storage.keys.KeyStore`). Blocking: call it in
        a worker thread."""
        if principal is None and api_key:
            principal = self.keys.authenticate(api_key)  # cached; a read, not in the upload's transactions
            authorize(principal, UPLOAD_ROLES, drifter_id=drifter_id)
            if (refusal := over_rate(self.upload_rate, principal)) is not None:
                raise keep_refused(self.sessions, drifter_id, raw, refusal)
        with pinned_session(self.sessions) as session:
            return ingest_upload(
                session, self.registry, drifter_id, raw, max_steps=self.settings.max_log_steps,
                options=options or self.ingest_options, principal=principal, api_key=api_key,
            )

    async def upload_async(self, drifter_id: str, raw: bytes, *, principal: Principal | None = None) -> IngestResult:
        """:meth:`upload` in an ingest thread (bounded by :attr:`limiter`), except that a
        duplicate waits for its twin on the event loop, holding no ingest thread, no database
        connection and no write lock: a byte-identical copy of an upload this process is
        handling gets the twin's answer once it is stored (:class:`_Twins`); any other
        duplicate (other bytes, or its twin in another process) tries in a thread, each try
        answering at once, and waits asynchronously between tries, up to ``inflight_wait_s``.
        First of all, an upload past its drifter key's rate is refused (:mod:`service.ingest.rate`)."""
        if (refusal := over_rate(self.upload_rate, principal)) is not None:
            raise await anyio.to_thread.run_sync(keep_refused, self.sessions, drifter_id, raw, refusal)
        key = (drifter_id, hashlib.sha256(raw).digest())
        twin = self.twins.get(key)
        if twin is not None:
            with anyio.move_on_after(self.ingest_options.inflight_wait_s):
                await twin.done.wait()
            if twin.result is not None:
                return IngestResult(twin.result.log, replayed=True)  # what the stored log replays
            # the twin failed, or still runs: the stored outcome answers, as for any duplicate
            return await self._upload_retrying(drifter_id, raw, principal)
        twin = self.twins.lead(key)
        try:
            twin.result = await self._upload_retrying(drifter_id, raw, principal)
            return twin.result
        finally:
            self.twins.release(key)

    async def _upload_retrying(self, drifter_id: str, raw: bytes, principal: Principal | None) -> IngestResult:
        """:meth:`upload` in an ingest thread, tried again after an asynchronous wait while its
        log is being processed by another request (at most ``inflight_wait_s``)."""
        no_wait = dataclasses.replace(self.ingest_options, inflight_wait_s=0.0)
        deadline = anyio.current_time() + self.ingest_options.inflight_wait_s
        delay = self.ingest_options.poll_s
        while True:
            try:
                return await anyio.to_thread.run_sync(
                    functools.partial(self.upload, drifter_id, raw, principal=principal, options=no_wait),
                    limiter=self.limiter,
                )
            except LogInProgress:
                if anyio.current_time() >= deadline:
                    raise
            await anyio.sleep(delay)
            delay = min(2 * delay, 0.2)

    def reprocess_rejected(self, rejected_id: int) -> IngestResult:
        """:func:`service.ingest.pipeline.reprocess_rejected` of a kept rejected upload (blocking)."""
        with pinned_session(self.sessions) as session:
            row = get_rejected(session, rejected_id)
            return reprocess_rejected(
                session, self.registry, row, max_steps=self.settings.max_log_steps, options=self.ingest_options
            )

    def reprocess_failed(self, drifter_id: str, log_id: str) -> IngestResult:
        """:func:`service.ingest.pipeline.reprocess_failed` of a stored failed log (blocking)."""
        with pinned_session(self.sessions) as session:
            row = get_log_row(session, drifter_id, log_id)
            session.commit()  # the read's transaction ends before the reprocessing's writes
            return reprocess_failed(
                session, self.registry, row, max_steps=self.settings.max_log_steps, options=self.ingest_options
            )


def make_services(settings: Settings) -> Services:
    """The objects of one process for ``settings`` (a new engine and pool, an empty model cache)."""
    engine = make_engine(settings.database_url, pool_size=settings.db_pool_size)
    readers = make_read_sessionmaker(engine)
    return Services(
        settings=settings,
        engine=engine,
        sessions=make_sessionmaker(engine),
        readers=readers,
        registry=ModelRegistry(settings.model_dir, ModelCache(settings.model_cache_size)),
        limiter=anyio.CapacityLimiter(settings.localize_threads),
        ingest_options=IngestOptions(
            lease_s=settings.lease_s, inflight_wait_s=settings.inflight_wait_s,
            numba_threads=settings.numba_threads, max_future_s=settings.max_future_s,
            max_attempts=settings.max_log_attempts, max_work=settings.max_work_cell_steps, validity=settings.validity,
            localize_slots=threading.BoundedSemaphore(settings.localize_slots),
            strict_fixes=settings.strict_fixes,
        ),
        keys=KeyStore(readers, ttl_s=settings.api_key_cache_s, unknown_ttl_s=settings.unknown_key_cache_s),
        upload_rate=UploadRate(settings.upload_burst, settings.upload_interval_s) if settings.upload_burst else None,
    )
