"""Pydantic models of the data the service hands out over HTTP and zenoh alike: a stored log with
its track summary (what an upload answers and the gateway publishes), a drifter, a model; and the
rules for drifter ids. Built from ORM rows with ``from_row`` constructors. The shapes only HTTP
uses (pages, health, GeoJSON documents) are in :mod:`service.api.schemas`.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from driftloc.log import LOG_ID_MAX_LENGTH, LOG_ID_PATTERN
from service.problems import Problem
from service.storage.logs import StoredLog
from service.storage.tables import (
    Drifter,
    Log,
    LogStatus,
    ModelRecord,
    ModelStatus,
    Region,
    RejectedLog,
    RejectedStatus,
)

#: drifter ids follow the same rule as log ids (letters, digits, '.', '_', '-')
DrifterId = Annotated[
    str, Field(min_length=1, max_length=LOG_ID_MAX_LENGTH, pattern=LOG_ID_PATTERN)
]
LogId = DrifterId


def end_time(start: datetime, n_steps: int, interval_s: float) -> datetime:
    """Time of a log's last position (``OverflowError`` past the year 9999)."""
    return start + timedelta(seconds=n_steps * interval_s)


def drifter_path(drifter_id: str) -> str:
    return f"/drifters/{drifter_id}"


def log_path(drifter_id: str, log_id: str) -> str:
    return f"{drifter_path(drifter_id)}/logs/{log_id}"


class Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class PointOut(Out):
    """One localized position."""

    time: datetime
    lat: float
    lon: float
    cell: int = Field(description="cell id in the model")
    posterior: float = Field(description="posterior probability of the cell at that time")
    credible_area_km2: float = Field(description="area of the 90 % credible region")


class RegionOut(Out):
    """Where the last point lies in the model's long-term structure."""

    label: str = Field(
        description="B_i (attractor), B(j) (domain), B(i,j,...) (boundary; 'out' among them: it may leave the "
        "domain) or outside (the track left the domain through an open edge)"
    )
    kind: str = Field(description="attractor, domain, boundary or outside")
    cell: int = Field(description="the model's cell; -1 outside the domain")
    absorption: dict[str, float] = Field(
        description="probability of ending in each attractor, by label"
    )
    metastable_region: int | None = Field(
        default=None,
        description="metastable region (id 1..k) of the last point; null in the transition zone"
        " or when the model has no metastable regions",
    )
    metastable_probabilities: dict[str, float] | None = Field(
        default=None,
        description="probability of each metastable region under the final posterior, by id"
        " ('1'..'k'); null when the model has no metastable regions",
    )
    metastable_transition: float | None = Field(
        default=None, description="probability of the transition zone (between the regions)"
    )
    exit_7d: float | None = Field(
        default=None, description="probability of leaving the model's domain within 7 days"
    )


class LogOut(Out):
    """A stored log and its result (track summary, region) or the problem it met."""

    drifter_id: str
    log_id: str
    status: LogStatus
    received_at: datetime
    processed_at: datetime | None
    start_time: datetime
    end_time: datetime
    interval_s: float
    depth_m: float
    n_steps: int
    model_id: str | None
    log_probability: float | None
    last: PointOut | None = Field(description="last localized position (status done)")
    region: RegionOut | None
    problem: Problem | None = Field(description="why the log is unmatched or failed")
    attempts: int = Field(
        0, description="processing attempts (the upload's and every takeover's, counted afresh by a reprocessing); "
        "a log whose processing failed DRIFTLOC_MAX_LOG_ATTEMPTS times is failed"
    )
    warnings: list[str] = Field(
        default=[], description="what the track warns about: an end fix unreachable or very unlikely under the "
        "model, a start moved to water, a log past its model's time (422 instead when the deployment sets "
        "DRIFTLOC_STRICT_FIXES)"
    )
    declination_deg: float | None = Field(
        None, description="magnetic declination applied to the readings (degrees, east positive), for a log "
        "in magnetic north"
    )
    wmm_model: str | None = Field(None, description="World Magnetic Model release of the declination")
    left_domain_at: datetime | None = Field(
        None, description="open edges: when the track's most likely path left the model's domain (its first point "
        "outside, cell -1; the track ends there); null when it stays inside"
    )
    outside_probability: float | None = Field(
        None, description="posterior probability that the drifter is outside the model's domain at the end"
    )
    held_from: datetime | None = Field(
        None, description="validity: the log runs past the time its model covers; from this time on (the start of "
        "its first step past the end) the model's last matrix was held (DRIFTLOC_VALIDITY=hold); null when inside"
    )
    held_until: datetime | None = Field(
        None, description="validity: the log starts before the time its model covers; until this time the model's "
        "first matrix was used; null when inside"
    )
    url: str
    track_url: str | None

    @classmethod
    def from_row(
        cls,
        row: Log,
        *,
        region: Region | RegionOut | None = None,
        last: PointOut | None = None,
    ) -> LogOut:
        url = log_path(row.drifter_id, row.log_id)
        done = row.status == LogStatus.done
        return cls(
            drifter_id=row.drifter_id, log_id=row.log_id, status=LogStatus(row.status),
            received_at=row.received_at, processed_at=row.processed_at,
            start_time=row.start_time,
            end_time=end_time(row.start_time, row.n_steps, row.interval_s),
            interval_s=row.interval_s, depth_m=row.depth_m, n_steps=row.n_steps,
            model_id=row.model_id, log_probability=row.log_probability,
            last=last,
            region=RegionOut.model_validate(region) if region is not None else None,
            problem=Problem.model_validate(row.problem) if row.problem else None, attempts=row.attempts or 0,
            warnings=list(row.warnings or ()), declination_deg=row.declination_deg, wmm_model=row.wmm_model,
            left_domain_at=row.left_domain_at, outside_probability=row.outside_probability,
            held_from=row.held_from, held_until=row.held_until,
            url=url, track_url=f"{url}/track" if done else None,
        )


    @classmethod
    def of(cls, stored: StoredLog) -> LogOut:
        """The view of a stored log with its region and last point."""
        last = PointOut(**stored.last) if stored.last is not None else None
        return cls.from_row(stored.row, region=stored.region, last=last)


def log_outs(stored: Sequence[StoredLog]) -> list[LogOut]:
    """The views of stored logs (:func:`service.storage.logs.stored_logs`), in their order."""
    return [LogOut.of(s) for s in stored]


class LogDetail(LogOut):
    """A stored log with the request body it arrived in, verbatim."""

    raw: str = Field(description="the uploaded log exactly as received")

    @classmethod
    def of(cls, stored: StoredLog) -> LogDetail:
        return cls(**LogOut.of(stored).model_dump(), raw=stored.row.raw)


class RejectedLogOut(Out):
    """An upload refused for its content, kept with its problem (``rejected``) until a
    reprocessing after a fix stores it as a log (``accepted``: ``log_url``)."""

    id: int
    drifter_id: str
    log_id: str | None = Field(description="the upload's log_id, if it has a readable one")
    status: RejectedStatus
    received_at: datetime
    reprocessed_at: datetime | None
    problem: Problem = Field(description="why it was refused (the drifter's 4xx answer)")
    url: str
    log_url: str | None = Field(description="the stored log once accepted")

    @classmethod
    def from_row(cls, row: RejectedLog) -> RejectedLogOut:
        accepted = row.status == RejectedStatus.accepted and row.log_id is not None
        return cls(
            id=row.id, drifter_id=row.drifter_id, log_id=row.log_id, status=RejectedStatus(row.status),
            received_at=row.received_at, reprocessed_at=row.reprocessed_at,
            problem=Problem.model_validate(row.problem), url=f"/rejected-logs/{row.id}",
            log_url=log_path(row.drifter_id, row.log_id) if accepted else None,
        )


class RejectedLogDetail(RejectedLogOut):
    """A rejected upload with its body, verbatim."""

    raw: str = Field(description="the upload exactly as received")

    @classmethod
    def from_row(cls, row: RejectedLog) -> RejectedLogDetail:
        return cls(**RejectedLogOut.from_row(row).model_dump(), raw=row.raw)


class DrifterOut(Out):
    """A drifter and its last known position."""

    id: str
    created_at: datetime
    last_time: datetime | None
    last_lat: float | None
    last_lon: float | None
    last_region: str | None = Field(description="region label of the last position")
    last_region_kind: str | None
    last_log_id: str | None
    surfacing_interval_s: float | None = Field(
        None, description="seconds between two surfacings the drifter is expected to keep (set by an operator)"
    )
    due_at: datetime | None = Field(None, description="expected next surfacing: last fix + surfacing interval")
    overdue_at: datetime | None = Field(None, description="from when the drifter is overdue: due + the grace")
    overdue: bool = Field(False, description="no log since overdue_at")
    url: str
    track_url: str
    prediction_url: str

    @classmethod
    def from_row(cls, row: Drifter, grace_s: float, now: datetime | None = None) -> DrifterOut:
        """The drifter of ``row``; overdue after ``grace_s`` seconds past its due time (at ``now``,
        default the current time)."""
        url = drifter_path(row.id)
        late = row.overdue_at(grace_s)
        return cls(
            id=row.id, created_at=row.created_at, last_time=row.last_time,
            last_lat=row.last_lat, last_lon=row.last_lon, last_region=row.last_region_label,
            last_region_kind=row.last_region_kind, last_log_id=row.last_log_id,
            surfacing_interval_s=row.surfacing_interval_s, due_at=row.due_at(), overdue_at=late,
            overdue=late is not None and late < (now or datetime.now(UTC)), url=url,
            track_url=f"{url}/track", prediction_url=f"{url}/prediction",
        )


class ModelOut(Out):
    """A registered model."""

    id: str
    name: str
    status: ModelStatus
    depth: float = Field(description="metres, positive down")
    dt: float = Field(description="time step in seconds (the compass interval it serves)")
    r: float
    rule: str
    boundary: str
    bbox: tuple[float, float, float, float] = Field(
        description="lon_min, lat_min, lon_max, lat_max in degrees"
    )
    valid_from: datetime | None
    valid_to: datetime | None
    n_cells: int
    time_varying: bool
    artifact_path: str
    checksum: str
    created_at: datetime
    registered_at: datetime
    loaded: bool = Field(description="held in this process's model cache")
    url: str
    reader: str | None = Field(None, description="forecast reader of its source: roms, croco or cf (null: not recorded)")
    forecast_variables: str | None = Field(None, description="velocity variables read, e.g. u/v or uo/vo")

    @classmethod
    def from_row(cls, row: ModelRecord, *, loaded: bool) -> ModelOut:
        return cls(
            id=row.id, name=row.name, status=ModelStatus(row.status), depth=row.depth, dt=row.dt,
            r=row.r, rule=row.rule, boundary=row.boundary,
            bbox=(row.lon_min, row.lat_min, row.lon_max, row.lat_max),
            valid_from=row.valid_from, valid_to=row.valid_to, n_cells=row.n_cells,
            time_varying=row.time_varying, artifact_path=row.artifact_path,
            checksum=row.checksum, created_at=row.created_at, registered_at=row.registered_at,
            loaded=loaded, url=f"/models/{row.id}", reader=row.reader,
            forecast_variables=row.forecast_variables,
        )


class AttractorOut(BaseModel):
    index: int
    label: str
    cells: int


class TransientGroupOut(BaseModel):
    label: str
    kind: str
    domiciles: list[int]
    cells: int
    leaves: bool = Field(False, description="the cells can also leave the domain through an open edge (B(..,out))")


class ModelSummary(BaseModel):
    """The model's long-term structure: attractors and their domains / boundary regions."""

    model_config = ConfigDict(extra="allow")

    n_cells: int | None = None
    n_scc: int | None = None
    attractors: list[AttractorOut] = []
    transient_groups: list[TransientGroupOut] = []
    transient_cells: int | None = None


class ModelDetail(ModelOut):
    summary: ModelSummary

    @classmethod
    def from_record(cls, row: ModelRecord, *, loaded: bool) -> ModelDetail:
        base = ModelOut.from_row(row, loaded=loaded)
        return cls(**base.model_dump(), summary=ModelSummary.model_validate(row.summary))
