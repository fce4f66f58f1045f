"""The objects every front door of the service shares in one process: settings, the database
engine and its sessions, the model registry with its cache of loaded models, the API key store
and the options of the ingest pipeline. The HTTP app, the zenoh gateway and the job worker each
make one :class:`Services` with :func:`make_services` and call :meth:`Services.upload` for an
upload."""

from __future__ import annotations

import functools
import hashlib
import logging
import threading
from dataclasses import dataclass, field

import anyio
from anyio import CapacityLimiter
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from service.access import UPLOAD_ROLES, Principal, authorize, missing_key
from service.errors import LogInProgress
from service.ingest.known import KnownDrifters
from service.ingest.pipeline import (
    IngestOptions,
    IngestResult,
    ingest_upload,
    reprocess_failed,
    reprocess_rejected,
)
from service.ingest.rate import UploadRate, keep_refused, over_rate
from service.prediction import PredictionCache
from service.settings import Settings, warn_deprecated
from service.storage.engine import make_engine, make_read_sessionmaker, make_sessionmaker, pinned_session
from service.storage.keys import KeyStore
from service.storage.logs import get_log_row
from service.storage.modelcache import ModelCache
from service.storage.registry import ModelRegistry
from service.storage.rejected import get_rejected

log = logging.getLogger(__name__)


#: the first pause (s) before looking again at a log another request is processing; it doubles
#: with each look, up to :data:`LOOK_AGAIN_MAX_S`
LOOK_AGAIN_S = 0.01
LOOK_AGAIN_MAX_S = 0.2


@dataclass(eq=False)
class _Twin:
    """An upload being handled, for byte-identical copies of it to wait on."""

    done: anyio.Event = field(default_factory=anyio.Event)
    result: IngestResult | None = None  #: its answer, once stored


class _Twins:
    """The uploads this process is handling, by (drifter id, sha256 of the body): a duplicate
    storm (a drifter retrying before its first try was answered, many copies at once) costs one
    ingest and one localization, and the copies wait on the event loop. Used from the one event
    loop of the process (uvicorn's, or the zenoh gateway's portal: no lock); an entry lives as
    long as its request."""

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
    #: the uploads in progress (HTTP or zenoh), for their byte-identical duplicates (:meth:`upload_async`)
    twins: _Twins = field(default_factory=_Twins)
    #: the prediction answers this process gave (:func:`service.prediction.predict_drifter`)
    predictions: PredictionCache = field(default_factory=PredictionCache)
    #: the upload rate of each drifter key (``None``: unbounded)
    upload_rate: UploadRate | None = None

    def authenticate(self, api_key: str | None) -> Principal:
        """The caller of an upload that carried ``api_key`` (zenoh: its attachment or envelope),
        through the cached :class:`~service.storage.keys.KeyStore`;
        :class:`~service.errors.Unauthorized` without a valid key. Blocking on a cache miss."""
        if not api_key:
            raise missing_key()
        return self.keys.authenticate(api_key)

    def upload(
        self, drifter_id: str, raw: bytes, *, principal: Principal | None = None, api_key: str | None = None
    ) -> IngestResult:
        """:func:`service.ingest.pipeline.ingest_upload` with this process's registry, limits and
        options, in a session pinned to one connection: one try, answering at once
        (:class:`~service.errors.LogInProgress` while another request processes the same log;
        :meth:`upload_async` waits). The caller is ``principal``, or the owner of ``api_key``.
        Blocking: call it in a worker thread."""
        if principal is None:
            principal = self.authenticate(api_key)  # cached; a read, not in the upload's transactions
        with pinned_session(self.sessions) as session:
            return ingest_upload(
                session, self.registry, drifter_id, raw, max_steps=self.settings.max_log_steps,
                options=self.ingest_options, principal=principal,
            )

    async def upload_async(self, drifter_id: str, raw: bytes, *, principal: Principal) -> IngestResult:
        """:meth:`upload` by ``principal`` in an ingest thread (bounded by :attr:`limiter`): what
        every gateway calls (HTTP on its event loop, zenoh through a portal to one). A duplicate
        waits on the event loop, holding no ingest thread, no database connection and no write
        lock: a byte-identical copy of an upload this process is handling gets the twin's answer
        once it is stored (:class:`_Twins`); any other duplicate (other bytes, or its twin in
        another process) looks again after a pause (:meth:`_upload_waiting`). Either wait lasts
        at most ``inflight_wait_s``. Before any of it, an upload past its drifter key's rate is
        refused and kept as a rejected log (:mod:`service.ingest.rate`)."""
        authorize(principal, UPLOAD_ROLES, drifter_id=drifter_id)  # before a twin's answer is shared
        if (refusal := over_rate(self.upload_rate, principal)) is not None:
            raise await anyio.to_thread.run_sync(keep_refused, self.sessions, drifter_id, raw, refusal)
        key = (drifter_id, hashlib.sha256(raw).digest())
        twin = self.twins.get(key)
        if twin is not None:
            with anyio.move_on_after(self.settings.inflight_wait_s):
                await twin.done.wait()
            if twin.result is not None:
                return IngestResult(twin.result.log, replayed=True)  # what the stored log replays
            # the twin failed, or still runs: the stored outcome answers, as for any duplicate
            return await self._upload_waiting(drifter_id, raw, principal)
        twin = self.twins.lead(key)
        try:
            twin.result = await self._upload_waiting(drifter_id, raw, principal)
            return twin.result
        finally:
            self.twins.release(key)

    async def _upload_waiting(self, drifter_id: str, raw: bytes, principal: Principal) -> IngestResult:
        """The one wait for a log another request is processing: :meth:`upload` in an ingest
        thread, tried again after an asynchronous pause (from :data:`LOOK_AGAIN_S`, doubling up to
        :data:`LOOK_AGAIN_MAX_S`) while it answers :class:`~service.errors.LogInProgress`, for at
        most ``inflight_wait_s`` (then that 409 with ``Retry-After``)."""
        deadline = anyio.current_time() + self.settings.inflight_wait_s
        delay = LOOK_AGAIN_S
        attempt = functools.partial(self.upload, drifter_id, raw, principal=principal)
        while True:
            try:
                return await anyio.to_thread.run_sync(attempt, limiter=self.limiter)
            except LogInProgress:
                left = deadline - anyio.current_time()
                if left <= 0:
                    raise
            # the last pause is cut to the deadline, so the wait lasts the whole inflight_wait_s
            await anyio.sleep(min(delay, left))
            delay = min(2 * delay, LOOK_AGAIN_MAX_S)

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
    """The objects of one process for ``settings`` (a new engine and pool, an empty model cache);
    a deprecated setting among them is logged, once per process."""
    warn_deprecated(settings, log)
    engine = make_engine(settings.database_url, pool_size=settings.db_pool_size)
    readers = make_read_sessionmaker(engine)
    return Services(
        settings=settings,
        engine=engine,
        sessions=make_sessionmaker(engine),
        readers=readers,
        registry=ModelRegistry(settings.model_dir, ModelCache(settings.model_cache_size)),
        limiter=anyio.CapacityLimiter(settings.concurrency),
        ingest_options=IngestOptions(
            lease_s=settings.lease_s, numba_threads=settings.numba_threads_per_localization,
            max_future_s=settings.max_future_s, max_attempts=settings.max_log_attempts, max_work=settings.max_work_cell_steps, validity=settings.validity,
            localize_slots=threading.BoundedSemaphore(settings.concurrency), known_drifters=KnownDrifters(),
            strict_fixes=settings.strict_fixes,
        ),
        keys=KeyStore(readers, ttl_s=settings.api_key_cache_s, unknown_ttl_s=settings.unknown_key_cache_s),
        upload_rate=UploadRate(settings.upload_burst, settings.upload_interval_s) if settings.upload_burst else None,
    )
