"""The zenoh gateway: drifters upload logs over zenoh, through the same ingest function as HTTP.

* a queryable on ``driftloc/drifters/*/logs``: a ``get`` whose payload is the log is answered with
  the track summary (``LogOut`` JSON, as ``POST /drifters/{id}/logs`` answers 201) or with problem
  details as an error reply (``application/problem+json``, the same document HTTP sends);
* a subscriber on the same key: a ``put`` is a fire-and-forget upload;
* each new track summary is published on ``driftloc/tracks/{drifter_id}``, whichever way its
  log came (HTTP, zenoh, reprocessing): the gateway tails the database's outbox
  (:mod:`service.gateway.outbox`) every ``gateway_publish_interval_s``;
* a liveliness token ``driftloc/gateways/{gateway_id}`` says the gateway is up.

Zenoh calls the callbacks on its own threads: they only hand the work to a thread pool (bounded:
beyond ``max_pending`` uploads at once the answer is 503) and return. A pool thread authenticates
the upload and runs :meth:`~service.services.Services.upload_async` on the gateway's event loop
(an anyio blocking portal), as HTTP does: a duplicate of a log in progress waits there, holding
no ingest thread. Every query is answered, ok or error, whatever goes wrong; a malformed payload
never reaches further than an error reply.

The API key (issue 6) travels as the attachment (the key, optionally after ``Bearer``) or in an
envelope payload ``{"api_key": ..., "log": {...}}``; it is authenticated
(:meth:`~service.services.Services.authenticate`) before anything else happens to the upload.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import re
import socket
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import zenoh
from anyio.from_thread import BlockingPortal, start_blocking_portal
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from service.client.protocol import (
    JSON,
    LOGS_KEY,
    PROBLEM_JSON,
    ZenohOptions,
    drifter_of,
    gateway_key,
    log_key,
    read_secret,
    track_key,
)
from service.errors import BodyTooLarge, InvalidInput, InvalidRequest, ServiceError
from service.gateway.outbox import BATCH, Published, publish_pending
from service.ingest.pipeline import IngestResult
from service.polling import poll
from service.problems import problem_for
from service.schemas import LogOut
from service.services import Services, make_services
from service.settings import Settings

log = logging.getLogger(__name__)


class GatewayBusy(ServiceError):
    status, slug, title = 503, "gateway-busy", "Gateway busy"


class UploadEnvelope(BaseModel):
    """A zenoh upload carrying its API key next to the log."""

    model_config = ConfigDict(extra="forbid")

    log: dict[str, Any] = Field(description="the compass log")
    api_key: str | None = Field(None, max_length=1024)


def zenoh_password(settings: Settings) -> str | None:
    """The gateway's zenoh password: ``DRIFTLOC_ZENOH_PASSWORD_FILE``'s first line, else
    ``DRIFTLOC_ZENOH_PASSWORD`` (raises ``ValueError`` naming the file if it cannot be read)."""
    if settings.zenoh_password_file is not None:
        return read_secret(settings.zenoh_password_file, "zenoh password")
    return settings.zenoh_password.get_secret_value() if settings.zenoh_password else None


def zenoh_options(settings: Settings) -> ZenohOptions:
    def path(p: object) -> str | None:
        return str(p) if p else None

    return ZenohOptions(
        mode=settings.zenoh_mode,
        connect=tuple(settings.zenoh_connect),
        listen=tuple(settings.zenoh_listen),
        scouting=settings.zenoh_scouting,
        config_file=path(settings.zenoh_config_file),
        user=settings.zenoh_user,
        password=zenoh_password(settings),
        root_ca=path(settings.zenoh_root_ca),
    )


def default_gateway_id() -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "-", f"{socket.gethostname()}-{os.getpid()}")


def _bytes(z: zenoh.ZBytes | None) -> bytes:
    return b"" if z is None else z.to_bytes()


def _key_from_attachment(attachment: bytes) -> str | None:
    text = attachment.decode("utf-8", "replace").strip()
    return text.removeprefix("Bearer ").strip() or None


def split_upload(payload: bytes, attachment: bytes) -> tuple[bytes, str | None]:
    """The log's JSON and the API key of an upload: a bare log (key in the attachment, if any)
    or an :class:`UploadEnvelope`. A payload that is not JSON is passed on for the log parser to
    report."""
    api_key = _key_from_attachment(attachment) if attachment else None
    if not payload.lstrip().startswith(b"{") or b'"log"' not in payload:
        return payload, api_key
    try:
        doc = json.loads(payload)
    except ValueError:
        return payload, api_key
    if not isinstance(doc, dict) or "log" not in doc or "compass" in doc:
        return payload, api_key
    try:
        envelope = UploadEnvelope.model_validate(doc)
    except ValidationError as exc:
        raise InvalidRequest.from_errors(exc.errors(include_url=False), prefix="body") from exc
    return json.dumps(envelope.log).encode(), envelope.api_key or api_key


class Gateway:
    """Serves log uploads over ``session`` with ``services`` (see the module docstring)."""

    def __init__(
        self,
        services: Services,
        session: zenoh.Session,
        *,
        gateway_id: str | None = None,
        threads: int | None = None,
        max_pending: int | None = None,
    ) -> None:
        settings = services.settings
        self.services = services
        self.session = session
        self.gateway_id = gateway_id or settings.gateway_id or default_gateway_id()
        self._threads = threads or settings.concurrency
        self._slots = threading.BoundedSemaphore(max_pending or settings.gateway_max_pending)
        self._pool: ThreadPoolExecutor | None = None
        self._portal: BlockingPortal | None = None  #: the event loop the uploads wait on
        self._portal_cm: Any = None
        self._declared: list[Any] = []  # keep every entity referenced for the session's life
        self._publish_every_s = settings.gateway_publish_interval_s
        self._stop = threading.Event()
        self._publisher: threading.Thread | None = None

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> Gateway:
        self._portal_cm = start_blocking_portal()
        self._portal = self._portal_cm.__enter__()
        self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="gateway")
        self._declared = [
            self.session.declare_queryable(LOGS_KEY, self._on_query, complete=True),
            self.session.declare_subscriber(LOGS_KEY, self._on_put),
            self.session.liveliness().declare_token(gateway_key(self.gateway_id)),
        ]
        if self._publish_every_s > 0:
            self._stop.clear()
            self._publisher = threading.Thread(target=self._publish_loop, name="gateway-outbox", daemon=True)
            self._publisher.start()
        log.info("gateway %s serving %s", self.gateway_id, LOGS_KEY)
        return self

    def close(self) -> None:
        """Stop taking uploads (token first, so clients look elsewhere), finish those running."""
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except zenoh.ZError:  # the session is closed already
                pass
        self._declared = []
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self._portal_cm is not None:  # after the pool: no upload waits on its loop any more
            self._portal_cm.__exit__(None, None, None)
            self._portal_cm = self._portal = None
        if self._publisher is not None:  # after the pool: what it stored goes out first
            self._stop.set()
            self._publisher.join()
            self._publisher = None
        log.info("gateway %s stopped", self.gateway_id)

    def __enter__(self) -> Gateway:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- zenoh callbacks (zenoh's threads: hand off, never block) -----------------------------

    def _submit(self, fn: Any, *args: Any) -> bool:
        if not self._slots.acquire(blocking=False):
            return False
        try:
            assert self._pool is not None
            self._pool.submit(self._run_slot, fn, *args)
            return True
        except (RuntimeError, AssertionError):  # shutting down
            self._slots.release()
            return False

    def _run_slot(self, fn: Any, *args: Any) -> None:
        try:
            fn(*args)
        finally:
            self._slots.release()

    def _on_query(self, query: zenoh.Query) -> None:
        if not self._submit(self._answer, query):
            self._reply_problem(query, GatewayBusy("too many uploads in progress; retry shortly"))
            query.drop()

    def _on_put(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        key, payload, attachment = str(sample.key_expr), _bytes(sample.payload), _bytes(sample.attachment)
        if not self._submit(self._take_put, key, payload, attachment):
            log.warning("dropped a put on %s: the gateway is busy or closing", key)

    # -- work (pool threads) -----------------------------------------------------------------

    def _answer(self, query: zenoh.Query) -> None:
        try:
            key = str(query.key_expr)
            try:
                result = self.handle(key, _bytes(query.payload), _bytes(query.attachment))
            except Exception as exc:
                self._reply_problem(query, exc)
                return
            query.reply(
                query.key_expr,
                result.log.model_dump_json(),
                encoding=JSON,
                attachment=json.dumps({"replayed": result.replayed}),
            )
        except Exception:  # replying failed (session closing): nothing more can be done
            log.exception("could not answer a query")
        finally:
            query.drop()

    def _take_put(self, key: str, payload: bytes, attachment: bytes) -> None:
        try:
            self.handle(key, payload, attachment)
        except ServiceError as exc:
            log.info("put on %s refused: %s", key, exc.detail)
        except Exception:
            log.exception("put on %s failed", key)

    def _reply_problem(self, query: zenoh.Query, exc: BaseException) -> None:
        key = str(query.key_expr)
        problem, _ = problem_for(exc, instance=key)
        if problem.status >= 500 and not isinstance(exc, ServiceError):
            log.error("%s on %s", type(exc).__name__, key, exc_info=exc)
        try:
            query.reply_err(problem.model_dump_json(exclude_none=True), encoding=PROBLEM_JSON)
        except Exception:
            log.exception("could not send an error reply on %s", key)

    def handle(self, key: str, payload: bytes, attachment: bytes = b"") -> IngestResult:
        """One upload on ``key``: checked, split from its API key and ingested (raises the
        ingest exceptions, mapped to problem details by the caller)."""
        drifter_id = drifter_of(key)
        if drifter_id is None:
            raise InvalidInput(f"uploads go to {log_key('<drifter id>')}, not {key}")
        if not payload:
            raise InvalidInput("the compass log (JSON) must be the payload")
        limit = self.services.settings.max_body_bytes
        if len(payload) > limit:
            raise BodyTooLarge.over(limit)
        raw, api_key = split_upload(payload, attachment)
        principal = self.services.authenticate(api_key)
        if self._portal is None:
            raise GatewayBusy("the gateway is not running")
        return self._portal.call(functools.partial(self.services.upload_async, drifter_id, raw, principal=principal))

    def publish(self, out: LogOut) -> None:
        """Put one track summary on ``driftloc/tracks/{drifter_id}`` (raises if zenoh cannot)."""
        self.session.put(track_key(out.drifter_id), out.model_dump_json(), encoding=JSON)

    def publish_pending(self) -> Published:
        """One pass over the outbox: publish what became done since the last pass."""
        settings = self.services.settings
        with self.services.sessions() as session:
            return publish_pending(session, self.publish, max_age_s=settings.gateway_publish_max_age_s)

    def _publish_loop(self) -> None:
        """Publish the outbox every interval until :meth:`close` (:func:`service.polling.poll`:
        at once again after a full batch, after errors at intervals doubling up to 30 s), and
        once more on the way out."""

        def step() -> bool:
            done = self.publish_pending()
            if done.skipped:
                log.info("marked %d track(s) older than the publishing window as published", done.skipped)
            return done.taken >= BATCH  # more may be waiting

        poll(self._stop, step, self._publish_every_s, log, "publishing new tracks")
        try:
            self.publish_pending()
        except Exception:
            log.warning("could not publish the last new tracks", exc_info=True)


def run_gateway(
    settings: Settings, stop: threading.Event, *, options: ZenohOptions | None = None, connect_timeout_s: float = 120.0
) -> None:
    """Open a session (waiting up to ``connect_timeout_s`` for the router), serve until ``stop``
    is set, close everything."""
    services = make_services(settings)
    session = (options or zenoh_options(settings)).open(connect_timeout_s)
    try:
        with Gateway(services, session):
            stop.wait()
    finally:
        session.close()
        services.engine.dispose()
