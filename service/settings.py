"""Service configuration from ``DRIFTLOC_*`` environment variables or a ``.env`` file."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping
from functools import cache, lru_cache
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

DEFAULT_DATABASE_URL = "sqlite:///./driftloc.db"

#: a list read from one environment variable as comma-separated values (or a JSON list)
CommaList = Annotated[list[str], NoDecode]


class WebhookConfig(BaseModel):
    """One webhook of ``DRIFTLOC_FORWARD_WEBHOOKS`` (a JSON list of these)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    url: str = Field(pattern=r"^https?://", max_length=1000, description="where events are POSTed")
    secret: SecretStr = Field(min_length=1, description="HMAC-SHA256 key of the X-Driftloc-Signature header")
    events: list[str] | None = Field(
        None, description="event types it receives (default: all of them)"
    )
    name: str | None = Field(
        None, max_length=200, description="its name in /forwarding and the delivery table (default: the url)"
    )


class Settings(BaseSettings):
    """All knobs of the service; every field is read from ``DRIFTLOC_<FIELD NAME>``."""

    model_config = SettingsConfigDict(
        env_prefix="DRIFTLOC_", env_file=".env", extra="ignore", protected_namespaces=()
    )

    database_url: str = Field(
        DEFAULT_DATABASE_URL,
        description="SQLAlchemy URL: sqlite:///FILE (embedded default) or "
        "postgresql+psycopg://USER@HOST:PORT/DB",
    )
    model_dir: Path = Field(
        Path("./models"),
        description="directory of model artifacts; relative paths given to POST /models "
        "resolve against it, and the sample model is built here",
    )
    workers: int = Field(
        1, ge=1, description="uvicorn worker processes for `serve` (on SQLite always 1: `serve` runs one "
        "process there and says so when more were asked for)"
    )
    worker_healthcheck_s: int = Field(
        60, ge=1, description="seconds a `serve` worker may take to answer uvicorn's health check before "
        "it is killed and restarted (loading a model and its compiled kernels at start-up holds the "
        "interpreter for seconds on a busy machine: uvicorn's 5 s restarted such workers in a loop)"
    )
    localize_concurrency: int | None = Field(
        None, ge=1, description="uploads one process localizes at once, each in an ingest thread (its "
        "database work too); default: the CPUs this process may use shared among the workers, at least 1. "
        "Each localization gets CPUs / (workers x this) numba threads, at least 1"
    )
    localize_threads: int | None = Field(
        None, ge=1, description="deprecated alias of localize_concurrency (read as it when that is not set)"
    )
    numba_threads: int | None = Field(
        None, ge=1, description="deprecated: numba threads per localization, read as localize_concurrency = "
        "CPUs / (workers x numba_threads) when neither localize_concurrency nor localize_threads is set"
    )
    db_pool_size: int = Field(8, ge=1, description="database connections kept per process")
    api_key_cache_s: float = Field(
        5.0, ge=0, description="seconds a process remembers a valid API key (a revoked key stops "
        "working within this time; 0: look every key up in the database)"
    )
    unknown_key_cache_s: float = Field(
        10.0, ge=0, description="seconds a process remembers that a key id is unknown (requests with it are "
        "answered 401 without a database lookup; 0: look it up every time)"
    )
    max_auth_failures: int = Field(
        60, ge=1, description="401 answers per client address within auth_failure_window_s; past them "
        "the address gets 429 without its key being looked at"
    )
    auth_failure_window_s: float = Field(
        60.0, gt=0, description="the window (s) of max_auth_failures"
    )
    upload_burst: int = Field(
        24, ge=0, description="uploads a drifter key may send at once (its token bucket's size); past "
        "them and its rate (upload_interval_s) an upload is answered 429 too-many-uploads and kept as a "
        "rejected log; 0: no bound. Per process; admin keys are not bounded"
    )
    upload_interval_s: float = Field(
        3600.0, gt=0, description="seconds in which a drifter key gains one more upload (a drifter "
        "surfacing once a day uploads a log or a few; the default allows 24 a day and 24 at once)"
    )
    bootstrap_admin_key: bool | None = Field(
        None,
        description="on the first start (no API key ever created), create one admin key and write "
        "it to bootstrap_key_file; default: only for SQLite",
    )
    bootstrap_key_file: Path = Field(
        Path("./driftloc-admin.key"), description="where the first start writes the bootstrap admin key "
        "(mode 0600; its path is printed, never the key)"
    )
    recovery_interval_s: float = Field(
        30.0, ge=0, description="how often each API process looks for logs whose upload died before "
        "their track was stored (and at start); 0: never"
    )
    max_future_s: float = Field(
        3600.0, ge=0, description="how far in the future a log's last position may lie (clock skew); "
        "later is refused with 422"
    )
    validity: Literal["hold", "refuse"] = Field(
        "hold", description="a log running past (or starting before) the time its model covers: hold the "
        "model's last (first) matrix and say so in the track's validity property, or refuse it (422 log-rejected)"
    )
    prediction_max_horizon_s: float = Field(
        30 * 86400.0, gt=0,
        description="latest time a prediction may ask for, in seconds after the drifter's last fix (422 above)",
    )
    overdue_grace_s: float = Field(
        6 * 3600.0, ge=0, description="a drifter is overdue this many seconds after its expected surfacing "
        "(last fix + its surfacing interval) without a new log: the forwarder raises its overdue event"
    )
    max_body_bytes: int = Field(
        2_000_000, ge=1024, description="largest request body accepted (413 above)"
    )
    max_requests_in_flight: int = Field(
        64, ge=1, description="HTTP requests one process handles at once (each may hold a body of up to "
        "max_body_bytes); more are answered 503 overloaded with Retry-After before their body is read"
    )
    max_log_steps: int = Field(
        20_000, ge=1, description="most compass readings accepted in one log (422 above)"
    )
    strict_fixes: bool = Field(
        False, description="refuse a log (422 log-rejected) whose track would carry warnings: an end fix "
        "unreachable or very unlikely under the model, a start moved to water, a log past its model's "
        "time; otherwise the log is stored and its track carries the warnings"
    )
    max_log_attempts: int = Field(
        3, ge=1, description="attempts at processing one log (each killed its process or failed "
        "unexpectedly) before it is stored as failed instead of being retried"
    )
    max_work_cell_steps: int = Field(
        100_000_000, ge=1, description="most cells x (readings + 1) of one localization on its model "
        "(memory about 16 bytes each); a log above it is refused with 422 work-over-budget before any work"
    )
    model_cache_size: int = Field(4, ge=1, description="loaded models kept in memory (LRU)")
    inflight_wait_s: float = Field(
        20.0,
        gt=0,
        description="how long a duplicate upload waits for the same log being processed "
        "elsewhere before answering 409 (retry later)",
    )
    lease_s: float = Field(
        60.0,
        gt=0,
        description="seconds a request may hold a received log before another request "
        "may take over its processing (crash recovery)",
    )
    bootstrap_sample: bool | None = Field(
        None,
        description="on `serve`, migrate and register the shipped sample model; "
        "default: only for SQLite",
    )

    # -- zenoh gateway (service/gateway/) -------------------------------------------------------
    zenoh_mode: Literal["peer", "client", "router"] = Field(
        "peer", description="zenoh session mode of the gateway"
    )
    zenoh_connect: CommaList = Field(
        [], description="zenoh endpoints to connect to, e.g. tcp/zenoh-router:7447 (comma-separated)"
    )
    zenoh_listen: CommaList = Field(
        [], description="zenoh endpoints to listen on, e.g. tcp/0.0.0.0:7447 (comma-separated)"
    )
    zenoh_scouting: bool = Field(
        True, description="multicast and gossip scouting (turn off when every endpoint is configured)"
    )
    zenoh_config_file: Path | None = Field(
        None, description="a zenoh JSON5 config file to start from (TLS, access control ...)"
    )
    zenoh_user: str | None = Field(
        None, description="the gateway's zenoh user name on a secured router (docker/zenoh/router.json5)"
    )
    zenoh_password_file: Path | None = Field(
        None, description="a file holding the zenoh user's password (first line)"
    )
    zenoh_password: SecretStr | None = Field(
        None, description="the zenoh user's password itself (prefer DRIFTLOC_ZENOH_PASSWORD_FILE)"
    )
    zenoh_root_ca: Path | None = Field(
        None, description="the CA certificate (PEM) that signed the router's TLS certificate, "
        "for `tls/HOST:PORT` endpoints"
    )
    gateway_id: str | None = Field(
        None, description="name in the gateway's liveliness token (default: host name and process id)"
    )
    gateway_max_pending: int = Field(
        64, ge=1, description="zenoh uploads queued or running at once; more are answered 503"
    )
    gateway_publish_interval_s: float = Field(
        0.5, ge=0, description="how often the gateway looks for new tracks to publish on "
        "`driftloc/tracks/{id}`, however they were uploaded (0: it publishes none)"
    )
    gateway_publish_max_age_s: float = Field(
        3600.0, gt=0, description="tracks processed longer ago than this are marked published without "
        "being sent (a gateway that was down for long does not flood subscribers with old tracks)"
    )

    # -- forwarding to webhooks and MQTT (service/forwarding/) ---------------------------------
    forward_webhooks: list[WebhookConfig] = Field(
        [], description='webhooks receiving track summaries and events, a JSON list of {"url", "secret", '
        '"events" (optional), "name" (optional)}'
    )
    forward_mqtt_url: str | None = Field(
        None, pattern=r"^mqtts?://", description="MQTT broker receiving the events, mqtt://[USER:PASSWORD@]HOST[:PORT] "
        "(mqtts:// for TLS)"
    )
    forward_mqtt_topic_prefix: str = Field(
        "driftloc", min_length=1, description="events go to PREFIX/DRIFTER_ID/EVENT_TYPE"
    )
    forward_mqtt_events: CommaList | None = Field(
        None, description="event types sent to MQTT (comma-separated; default: all of them)"
    )
    forward_mqtt_qos: int = Field(1, ge=0, le=2, description="MQTT quality of service of the events")
    forward_interval_s: float = Field(
        1.0, gt=0, description="how often `driftloc-service forward` looks for new events and due retries"
    )
    forward_timeout_s: float = Field(10.0, gt=0, description="seconds one delivery may take before it failed")
    forward_retry_base_s: float = Field(
        2.0, gt=0, description="wait before the first retry of a failed delivery; it doubles with each failure"
    )
    forward_retry_max_s: float = Field(900.0, gt=0, description="longest wait between two retries")
    forward_keep_delivered_s: float = Field(
        7 * 86400.0, ge=0, description="deliveries delivered longer ago than this are deleted (pending and "
        "failed ones are kept)"
    )
    forward_max_attempts: int = Field(
        200, ge=1, description="attempts of one delivery before it is marked failed (about two days at the "
        "default back-off)"
    )

    # -- jobs and rebuilds (service/jobs/) -----------------------------------------------------
    forecast_dir: Path = Field(
        Path("./forecasts"), description="ROMS forecasts; relative paths given to rebuilds resolve here"
    )
    rebuild_depths: Annotated[list[float], NoDecode] = Field(
        [0.0], description="depths (m, positive down) a rebuild builds by default (comma-separated)"
    )
    rebuild_dt_s: float = Field(43200.0, gt=0, description="model time step (s) of rebuilds by default")
    rebuild_validity_s: float = Field(
        86400.0, ge=0, description="seconds after a forecast's last record its model stays valid"
    )
    job_lease_s: float = Field(
        120.0, gt=0, description="a running job whose worker sent no heartbeat for this long is retried"
    )
    job_poll_s: float = Field(5.0, gt=0, description="how often an idle worker looks for jobs")
    job_max_attempts: int = Field(3, ge=1, description="attempts of a job before it is failed")
    dask_scheduler: str | None = Field(
        None, description="tcp://HOST:PORT of a Dask scheduler for builds (default: a LocalCluster)"
    )
    dask_workers: int | None = Field(None, ge=1, description="LocalCluster worker processes (default: CPUs)")

    @field_validator("zenoh_connect", "zenoh_listen", "rebuild_depths", "forward_mqtt_events", mode="before")
    @classmethod
    def _split_commas(cls, value: object) -> object:
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                return json.loads(text)
            return [part.strip() for part in text.split(",") if part.strip()]
        return value

    @property
    def is_sqlite(self) -> bool:
        return self.database_url.startswith("sqlite")

    @property
    def cpus_per_worker(self) -> int:
        """The CPUs this process may use shared among the :attr:`workers` (at least 1)."""
        return max(1, len(os.sched_getaffinity(0)) // self.workers)

    @property
    def concurrency(self) -> int:
        """Uploads this process localizes at once (its ingest threads and localization slots):
        :attr:`localize_concurrency`, else its deprecated aliases (:data:`DEPRECATED_VARIABLES`),
        else :attr:`cpus_per_worker`: more localizations at once than cores only evict each
        other's working set (about 3 MB for a 100-step log on the sample) from the CPU caches."""
        if self.localize_concurrency is not None:
            return self.localize_concurrency
        if self.localize_threads is not None:
            return self.localize_threads
        if self.numba_threads is not None:
            return max(1, self.cpus_per_worker // self.numba_threads)
        return self.cpus_per_worker

    @property
    def numba_threads_per_localization(self) -> int:
        """numba threads of one localization: the process's CPUs shared among its
        :attr:`concurrency` localizations (at least 1; only the checkpointed method for large
        models runs parallel kernels)."""
        return max(1, self.cpus_per_worker // self.concurrency)

    @property
    def should_bootstrap(self) -> bool:
        return self.is_sqlite if self.bootstrap_sample is None else self.bootstrap_sample

    @property
    def should_bootstrap_admin_key(self) -> bool:
        return self.is_sqlite if self.bootstrap_admin_key is None else self.bootstrap_admin_key


#: environment variables that configured process plumbing the service no longer has; still
#: accepted (any value) so that deployments setting them keep starting, and ignored
RETIRED_VARIABLES: dict[str, str] = {
    "DRIFTLOC_PIN_WORKERS": "workers are no longer pinned to CPUs",
    "DRIFTLOC_REBALANCE_CONNECTIONS": "connections are spread by the reverse proxy in front of the workers",
}


#: the settings read as another one's value (deprecated), by field: what they are read as
DEPRECATED_VARIABLES: dict[str, str] = {
    "localize_threads": "DRIFTLOC_LOCALIZE_THREADS is deprecated: it is read as DRIFTLOC_LOCALIZE_CONCURRENCY "
    "(uploads localized at once per process, each in an ingest thread of its own); set that instead",
    "numba_threads": "DRIFTLOC_NUMBA_THREADS is deprecated: it is read as DRIFTLOC_LOCALIZE_CONCURRENCY = "
    "CPUs / (workers x DRIFTLOC_NUMBA_THREADS), which gives each localization that many numba threads; "
    "set DRIFTLOC_LOCALIZE_CONCURRENCY instead",
}


def deprecated_variables(settings: Settings) -> list[str]:
    """What each deprecated setting given to ``settings`` (environment, ``.env`` or keyword) is
    read as, one sentence each."""
    return [why for name, why in DEPRECATED_VARIABLES.items() if name in settings.model_fields_set]


def warn_deprecated(settings: Settings, logger: logging.Logger) -> None:
    """Log :func:`deprecated_variables` of ``settings`` as warnings, each once per process."""
    for message in deprecated_variables(settings):
        _warn_once(message, logger)


@cache
def _warn_once(message: str, logger: logging.Logger) -> None:
    logger.warning("%s (see docs/service.md#configuration)", message)


def retired_variables(environ: Mapping[str, str] | None = None) -> list[str]:
    """What each retired variable set in ``environ`` (default: the process environment) no
    longer does, as one sentence per variable."""
    environ = os.environ if environ is None else environ
    return [
        f"{name} is ignored: {why} (see docs/operations.md)"
        for name, why in RETIRED_VARIABLES.items() if name in environ
    ]


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Process-wide settings, read once."""
    return Settings()
