"""ORM tables of the fleet service (SQLAlchemy 2.x typed declarative mapping), on a declarative
base with deterministic constraint names.

The schema is created and changed only by the Alembic migrations in ``service/storage/migrations``;
a test checks that autogenerate finds no difference between these classes and the migrations.
"""

from __future__ import annotations

from datetime import datetime, timedelta
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    BigInteger,
    CheckConstraint,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from driftloc.log import LOG_ID_MAX_LENGTH
from service.storage.types import JSONType, UTCDateTime, utcnow

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


#: auto-increment primary key: BIGINT on PostgreSQL, INTEGER (the rowid) on SQLite
BigId = BigInteger().with_variant(Integer(), "sqlite")

ID_LENGTH = LOG_ID_MAX_LENGTH


def _in(column: str, values: type[StrEnum]) -> str:
    return f"{column} IN ({', '.join(repr(v.value) for v in values)})"


class LogStatus(StrEnum):
    received = "received"  #: stored, not yet processed (or being processed)
    done = "done"  #: track and region stored
    unmatched = "unmatched"  #: no model covers its region, depth or date (reprocess later)
    failed = "failed"  #: the model rejects the log (e.g. start on land, impossible log)


class ModelStatus(StrEnum):
    active = "active"
    inactive = "inactive"


class KeyRole(StrEnum):
    drifter = "drifter"  #: uploads logs for its own drifter id only
    operator = "operator"  #: reads tracks, drifters, logs, models and jobs
    admin = "admin"  #: everything, including registering models and queuing rebuilds


class JobState(StrEnum):
    queued = "queued"
    running = "running"
    done = "done"
    failed = "failed"


class Drifter(Base):
    """A drifter and its last known position (updated when a newer track ends later)."""

    __tablename__ = "drifters"

    id: Mapped[str] = mapped_column(String(ID_LENGTH), primary_key=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    last_time: Mapped[datetime | None] = mapped_column(UTCDateTime())
    last_lat: Mapped[float | None] = mapped_column(Float)
    last_lon: Mapped[float | None] = mapped_column(Float)
    last_cell: Mapped[int | None] = mapped_column(Integer)
    last_region_label: Mapped[str | None] = mapped_column(String(64))
    last_region_kind: Mapped[str | None] = mapped_column(String(16))
    last_log_id: Mapped[str | None] = mapped_column(String(ID_LENGTH))
    #: seconds between two surfacings the drifter is expected to keep (set by an operator;
    #: NULL: not declared, never overdue)
    surfacing_interval_s: Mapped[float | None] = mapped_column(Float)
    #: the ``logs.id`` of the last log whose overdue spell has raised its ``overdue`` event
    overdue_log_pk: Mapped[int | None] = mapped_column(BigInteger)

    def due_at(self) -> datetime | None:
        """When the drifter is expected to surface next: its last fix plus its surfacing
        interval (``None``: no interval declared, or no fix yet)."""
        if self.surfacing_interval_s is None or self.last_time is None:
            return None
        return self.last_time + timedelta(seconds=float(self.surfacing_interval_s))

    def overdue_at(self, grace_s: float) -> datetime | None:
        """From when the drifter is overdue: :meth:`due_at` plus ``grace_s`` seconds."""
        due = self.due_at()
        return None if due is None else due + timedelta(seconds=float(grace_s))


class ModelRecord(Base):
    """A registered model artifact: where and when it applies and where it lives on disk."""

    __tablename__ = "models"
    __table_args__ = (
        CheckConstraint(_in("status", ModelStatus), name="status"),
        Index(None, "status", "depth"),
    )

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    depth: Mapped[float] = mapped_column(Float)
    dt: Mapped[float] = mapped_column(Float)
    r: Mapped[float] = mapped_column(Float)
    rule: Mapped[str] = mapped_column(String(32))
    boundary: Mapped[str] = mapped_column(String(32))
    lon_min: Mapped[float] = mapped_column(Float)
    lat_min: Mapped[float] = mapped_column(Float)
    lon_max: Mapped[float] = mapped_column(Float)
    lat_max: Mapped[float] = mapped_column(Float)
    valid_from: Mapped[datetime | None] = mapped_column(UTCDateTime())
    valid_to: Mapped[datetime | None] = mapped_column(UTCDateTime())
    n_cells: Mapped[int] = mapped_column(Integer)
    time_varying: Mapped[bool] = mapped_column()
    artifact_path: Mapped[str] = mapped_column(Text)
    checksum: Mapped[str] = mapped_column(String(64))
    status: Mapped[str] = mapped_column(String(16), default=ModelStatus.active)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    registered_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    summary: Mapped[dict[str, Any]] = mapped_column(JSONType)
    #: the forecast reader that read the model's source (roms, croco, cf); NULL: not recorded
    reader: Mapped[str | None] = mapped_column(String(32), nullable=True, default=None)
    #: the velocity variables it read (``u/v``, ``uo/vo`` ...); NULL: not recorded
    forecast_variables: Mapped[str | None] = mapped_column(String(200), nullable=True, default=None)


#: a done log whose track summary the gateway has not published yet (``logs`` columns)
UNPUBLISHED = text("status = 'done' AND published_at IS NULL")


#: a done log whose events the forwarder has not queued yet (``logs`` columns)
UNFORWARDED = text("status = 'done' AND forwarded_at IS NULL")


class DeliveryState(StrEnum):
    pending = "pending"  #: not delivered yet (first attempt, or retried at ``next_attempt_at``)
    delivered = "delivered"  #: the destination took it
    failed = "failed"  #: given up after the most attempts allowed


class Log(Base):
    """A compass log as received (verbatim), its processing status and result."""

    __tablename__ = "logs"
    __table_args__ = (
        UniqueConstraint("drifter_id", "log_id"),
        CheckConstraint(_in("status", LogStatus), name="status"),
        Index(None, "drifter_id", "start_time"),
        Index(None, "status"),
        # the outbox of the zenoh gateway (service.gateway.outbox): done logs whose summary is not out yet
        Index("ix_logs_unpublished", "id", postgresql_where=UNPUBLISHED, sqlite_where=UNPUBLISHED),
        # the outbox of the forwarder (service.forwarding): done logs whose events are not queued yet
        Index("ix_logs_unforwarded", "id", postgresql_where=UNFORWARDED, sqlite_where=UNFORWARDED),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    drifter_id: Mapped[str] = mapped_column(ForeignKey("drifters.id", ondelete="CASCADE"))
    log_id: Mapped[str] = mapped_column(String(ID_LENGTH))
    content_sha256: Mapped[str] = mapped_column(String(64))
    raw: Mapped[str] = mapped_column(Text)
    received_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    start_time: Mapped[datetime] = mapped_column(UTCDateTime())
    interval_s: Mapped[float] = mapped_column(Float)
    depth_m: Mapped[float] = mapped_column(Float)
    n_steps: Mapped[int] = mapped_column(Integer)
    start_lat: Mapped[float] = mapped_column(Float)
    start_lon: Mapped[float] = mapped_column(Float)
    status: Mapped[str] = mapped_column(String(16), default=LogStatus.received)
    lease_token: Mapped[str | None] = mapped_column(String(32))
    lease_until: Mapped[datetime | None] = mapped_column(UTCDateTime())
    processed_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    model_id: Mapped[str | None] = mapped_column(ForeignKey("models.id", ondelete="SET NULL"))
    problem: Mapped[dict[str, Any] | None] = mapped_column(JSONType)
    log_probability: Mapped[float | None] = mapped_column(Float)
    #: what the track warns about (``driftloc.hmm.Track.warnings``: end fix unreachable or very
    #: unlikely, start moved to water, log past its model's time); ``None`` before revision 0007
    warnings: Mapped[list[str] | None] = mapped_column(JSONType)
    #: the magnetic declination applied to the readings (degrees, east positive) and the World
    #: Magnetic Model release, for a log read from magnetic north
    declination_deg: Mapped[float | None] = mapped_column(Float)
    wmm_model: Mapped[str | None] = mapped_column(String(32))
    #: open edges: when the track's most likely path left the domain (its first point outside)
    #: and the posterior probability of being outside at the end (0009 -> 0010)
    left_domain_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    outside_probability: Mapped[float | None] = mapped_column(Float)
    #: validity: from ``held_from`` the model's last matrix was held (the log ran past its
    #: time), until ``held_until`` its first one (the log started before it)
    held_from: Mapped[datetime | None] = mapped_column(UTCDateTime())
    held_until: Mapped[datetime | None] = mapped_column(UTCDateTime())
    #: when the gateway published the track summary on zenoh (``None``: not yet, or not done)
    published_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    #: processing attempts (claims of its lease); a log still ``received`` after
    #: ``max_log_attempts`` of them (its localization crashed the process each time) is stored
    #: ``failed`` instead of being tried again
    attempts: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    #: when the forwarder queued the log's events for its destinations (``None``: not yet, or not done)
    forwarded_at: Mapped[datetime | None] = mapped_column(UTCDateTime())


class RejectedStatus(StrEnum):
    rejected = "rejected"  #: refused for its content; kept verbatim with its problem
    accepted = "accepted"  #: reprocessed after a fix: stored as a log (``log_id``)


class RejectedLog(Base):
    """An upload refused for its content (validation errors, a log ending in the future because
    the drifter's clock is wrong), kept verbatim with its problem so that nothing a drifter sends
    is lost; once per content and drifter. Bodies that are not JSON or over the size limit are not
    kept (only counted)."""

    __tablename__ = "rejected_logs"
    __table_args__ = (
        UniqueConstraint("drifter_id", "content_sha256"),
        CheckConstraint(_in("status", RejectedStatus), name="status"),
        Index(None, "status"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    #: not a foreign key: the drifter may have no stored log yet
    drifter_id: Mapped[str] = mapped_column(String(ID_LENGTH))
    #: the upload's ``log_id`` if it has a readable one
    log_id: Mapped[str | None] = mapped_column(String(ID_LENGTH))
    #: sha256 of the body as received
    content_sha256: Mapped[str] = mapped_column(String(64))
    raw: Mapped[str] = mapped_column(Text)
    received_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    problem: Mapped[dict[str, Any]] = mapped_column(JSONType)
    status: Mapped[str] = mapped_column(String(16), default=RejectedStatus.rejected)
    reprocessed_at: Mapped[datetime | None] = mapped_column(UTCDateTime())


class Delivery(Base):
    """One event of one log for one forwarding destination (a webhook or the MQTT broker) and
    its delivery state: queued by the forwarder, sent until the destination takes it."""

    __tablename__ = "deliveries"
    __table_args__ = (
        UniqueConstraint("log_pk", "event", "destination"),
        CheckConstraint(_in("state", DeliveryState), name="state"),
        Index(None, "state", "next_attempt_at"),
        Index(None, "destination", "state"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    log_pk: Mapped[int] = mapped_column(ForeignKey("logs.id", ondelete="CASCADE"))
    drifter_id: Mapped[str] = mapped_column(String(ID_LENGTH))
    event: Mapped[str] = mapped_column(String(32))
    destination: Mapped[str] = mapped_column(String(200))
    #: the event document sent (JSON object)
    payload: Mapped[dict[str, Any]] = mapped_column(JSONType)
    state: Mapped[str] = mapped_column(String(16), default=DeliveryState.pending)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    next_attempt_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    last_attempt_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    delivered_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    last_error: Mapped[str | None] = mapped_column(Text)


class TrackRecord(Base):
    """The localized track of a processed log: its T + 1 points as packed little-endian arrays
    (:mod:`service.storage.tracks` encodes and decodes them), one row per log.

    One row instead of a row per point: an upload writes one tuple, one index entry and one
    foreign-key check instead of about a hundred of each (on PostgreSQL 1.3 ms of the database's
    CPU less per 100-step log), and a track reads back as a few arrays."""

    __tablename__ = "tracks"

    log_pk: Mapped[int] = mapped_column(
        BigId, ForeignKey("logs.id", ondelete="CASCADE"), primary_key=True
    )
    n_points: Mapped[int] = mapped_column(Integer)
    first_time: Mapped[datetime] = mapped_column(UTCDateTime())
    last_time: Mapped[datetime] = mapped_column(UTCDateTime())
    #: int64 microseconds since 1970-01-01T00:00Z
    times: Mapped[bytes] = mapped_column(LargeBinary)
    #: float64 degrees
    lat: Mapped[bytes] = mapped_column(LargeBinary)
    lon: Mapped[bytes] = mapped_column(LargeBinary)
    #: int32 cell ids of the model
    cells: Mapped[bytes] = mapped_column(LargeBinary)
    #: float64 posterior probability of the track's cell
    posterior: Mapped[bytes] = mapped_column(LargeBinary)
    #: float64 km^2 of the 90 % credible region
    credible_area_km2: Mapped[bytes] = mapped_column(LargeBinary)


class Region(Base):
    """Region assignment of a log's last point: label, kind and absorption probabilities; and
    its metastable region (id 1..k, ``None`` in the transition zone), each region's probability
    under the final posterior, the transition zone's, and the probability of leaving the domain
    within 7 days (all ``None`` when the model has no metastable regions, format 1)."""

    __tablename__ = "regions"

    log_pk: Mapped[int] = mapped_column(
        BigId, ForeignKey("logs.id", ondelete="CASCADE"), primary_key=True
    )
    label: Mapped[str] = mapped_column(String(64))
    kind: Mapped[str] = mapped_column(String(16))
    cell: Mapped[int] = mapped_column(Integer)
    absorption: Mapped[dict[str, float]] = mapped_column(JSONType)
    metastable_region: Mapped[int | None] = mapped_column(Integer, nullable=True)
    metastable_probabilities: Mapped[dict[str, float] | None] = mapped_column(JSONType, nullable=True)
    metastable_transition: Mapped[float | None] = mapped_column(Float, nullable=True)
    exit_7d: Mapped[float | None] = mapped_column(Float, nullable=True)


class Job(Base):
    """A unit of background work (model rebuilds, reprocessing); claimed by workers."""

    __tablename__ = "jobs"
    __table_args__ = (
        CheckConstraint(_in("state", JobState), name="state"),
        Index(None, "state", "run_after"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    kind: Mapped[str] = mapped_column(String(32))
    state: Mapped[str] = mapped_column(String(16), default=JobState.queued)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    payload: Mapped[dict[str, Any]] = mapped_column(JSONType)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSONType)
    error: Mapped[str | None] = mapped_column(Text)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=3)
    locked_by: Mapped[str | None] = mapped_column(String(200))
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    run_after: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime())


class ForecastFile(Base):
    """A forecast file the watcher picked up (its path and content) and the rebuild job it
    queued: a file is queued once per content, whichever watcher sees it first."""

    __tablename__ = "forecast_files"
    __table_args__ = (UniqueConstraint("path", "sha256"),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    path: Mapped[str] = mapped_column(String(1024))
    sha256: Mapped[str] = mapped_column(String(64))
    size: Mapped[int] = mapped_column(BigInteger)
    seen_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))


class ApiKey(Base):
    """An API key: its public id (the prefix of the key, for lookup and for logs), the sha256 of
    the whole key (the key itself is never stored), its role and, for a drifter key, the one
    drifter it may upload for."""

    __tablename__ = "api_keys"
    __table_args__ = (
        CheckConstraint(_in("role", KeyRole), name="role"),
        CheckConstraint(
            "(role = 'drifter' AND drifter_id IS NOT NULL) OR (role <> 'drifter' AND drifter_id IS NULL)",
            name="drifter_scope",
        ),
    )

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    key_sha256: Mapped[str] = mapped_column(String(64))
    role: Mapped[str] = mapped_column(String(16))
    drifter_id: Mapped[str | None] = mapped_column(String(ID_LENGTH))
    name: Mapped[str | None] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
