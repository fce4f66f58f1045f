"""Pydantic models of the job side of the API: a job as ``GET /jobs`` shows it, and the bodies
of ``POST /models/rebuild`` and ``POST /models/{model_id}/calibrate``."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from service.storage.tables import Job, JobState

Depth = Annotated[float, Field(ge=0, le=11_000, description="metres, positive down")]


def job_path(job_id: int) -> str:
    return f"/jobs/{job_id}"


class JobOut(BaseModel):
    """A background job: what it does, how far it is, and how it ended."""

    id: int
    kind: str = Field(description="rebuild or calibrate")
    state: JobState
    progress: float = Field(ge=0, le=1, description="fraction done")
    attempts: int = Field(description="claims by a worker so far")
    max_attempts: int
    error: str | None = Field(description="why the last attempt failed")
    payload: dict[str, Any] = Field(description="what the job works on")
    result: dict[str, Any] | None = Field(description="its result (partial while it runs)")
    worker: str | None = Field(description="the worker running it (or that ran it last)")
    created_at: datetime
    run_after: datetime = Field(description="not claimed before this time (retry backoff)")
    started_at: datetime | None
    heartbeat_at: datetime | None
    finished_at: datetime | None
    url: str

    @classmethod
    def from_row(cls, row: Job) -> JobOut:
        return cls(
            id=row.id,
            kind=row.kind,
            state=JobState(row.state),
            progress=row.progress,
            attempts=row.attempts,
            max_attempts=row.max_attempts,
            error=row.error,
            payload=row.payload,
            result=row.result,
            worker=row.locked_by,
            created_at=row.created_at,
            run_after=row.run_after,
            started_at=row.started_at,
            heartbeat_at=row.heartbeat_at,
            finished_at=row.finished_at,
            url=job_path(row.id),
        )


class RebuildRequest(BaseModel):
    """Rebuild the models of a forecast file (ROMS, CROCO or CF currents), or of every forecast file
    in a directory."""

    model_config = ConfigDict(extra="forbid")

    roms: str = Field(
        min_length=1,
        max_length=4096,
        description="forecast file or directory inside the forecast directory (relative to it, or absolute)",
    )
    depths: list[Depth] | None = Field(
        None, min_length=1, max_length=100, description="depths to build (default: the configured ones)"
    )
    dt: float | None = Field(
        None, gt=0, le=30 * 86400, description="model time step in seconds (default: the configured one)"
    )
    validity_s: float | None = Field(
        None,
        ge=0,
        le=3650 * 86400,
        description="seconds after the forecast's last record each model stays valid",
    )
    reader: Literal["roms", "croco", "cf"] | None = Field(
        None, description="forecast reader (default: picked from each file's content)"
    )
    grid: str | None = Field(
        None,
        min_length=1,
        max_length=4096,
        description="separate grid file inside the forecast directory (CROCO *_grd.nc, ROMS files without coordinates)",
    )
    time_origin: datetime | None = Field(
        None, description="calendar origin of a time axis given since initialization (CROCO), UTC"
    )


Probability = Annotated[float, Field(ge=0, le=1)]


class CalibrateRequest(BaseModel):
    """Fit ``r`` and the compass accuracy ``q`` of a model to the stored logs it localized that
    have a surfacing fix (maximum likelihood over a grid), and register the result as a new
    model version; every field may be left out (``driftloc calibrate``'s defaults)."""

    model_config = ConfigDict(extra="forbid")

    r_values: list[Probability] | None = Field(
        None, min_length=1, max_length=20, description="the grid of r (default 0.4, 0.6, 0.8, 0.95)"
    )
    q_values: list[Probability] | None = Field(
        None, min_length=1, max_length=20, description="the grid of q (default 0.5, 0.6, 0.7, 0.8, 0.9)"
    )
    holdout: float | None = Field(
        None, ge=0, lt=1, description="share of the logs held back to measure the gain (default 0.25)"
    )
    seed: int | None = Field(None, ge=0, le=2**32 - 1, description="seed of the held-back split (default 0)")
