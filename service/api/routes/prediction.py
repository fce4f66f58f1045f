"""``/drifters/{drifter_id}/prediction`` (where a drifter will be, or is when overdue) and
``PATCH /drifters/{drifter_id}`` (its expected surfacing interval)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query
from pydantic import BaseModel, ConfigDict, Field

from service.api.deps import ReadSessionDep, ServicesDep, SessionDep, require
from service.api.problems import problem_responses
from service.api.routes.params import DrifterIdPath, Timestamp
from service.prediction import MAX_TIMES, predict_drifter
from service.schemas import DrifterOut
from service.storage.drifters import get_drifter

router = APIRouter(tags=["drifters"], dependencies=[Depends(require("operator", "admin"))])


class DrifterUpdate(BaseModel):
    """What an operator may set on a drifter."""

    model_config = ConfigDict(extra="forbid")

    surfacing_interval_s: float | None = Field(
        gt=0, le=10 * 366 * 86400.0,
        description="seconds between two surfacings the drifter is expected to keep; null: none (never overdue)",
    )


class MostLikely(BaseModel):
    cell: int = Field(description="water cell of highest probability (-1: all the mass has left the domain)")
    lon: float | None
    lat: float | None
    probability: float


class Position(BaseModel):
    lon: float
    lat: float


class PredictedRegion(BaseModel):
    level: float = Field(description="probability the region holds (0.5, 0.9)")
    area_km2: float
    n_cells: int
    includes_outside: bool = Field(description="the outside state (left the domain) is part of the region")
    polygon: dict[str, Any] | None = Field(description="GeoJSON MultiPolygon of its water cells")


class PredictionAt(BaseModel):
    model_config = ConfigDict(extra="allow")

    time: datetime
    most_likely: MostLikely
    mean: Position | None = Field(description="probability-weighted mean position over the water cells")
    outside_probability: float = Field(description="probability of having left the domain by then")
    regions: list[PredictedRegion]
    metastable: dict[str, Any] | None = Field(
        description="the metastable region of the most likely cell and each region's probability"
    )


class PredictionOut(BaseModel):
    """The predicted position of a drifter from its latest surfacing fix, at each time asked."""

    model_config = ConfigDict(extra="allow")

    drifter_id: str
    log_id: str = Field(description="the log whose track ends at the fix")
    start: dict[str, Any] = Field(description="kind, time, lon, lat of the fix")
    model: dict[str, Any] = Field(description="name, model_id, checksum of the model used")
    members: int = Field(description="chains averaged (forecast-error members)")
    predictions: list[PredictionAt]
    warnings: list[str]
    validity: dict[str, Any] | None


At = Annotated[
    list[Timestamp] | None,
    Query(
        description=f"times to predict at (ISO 8601, UTC if naive; repeat for several, at most {MAX_TIMES}); "
        "default: the drifter's expected surfacing when it lies ahead, else the coming whole hour (now)",
    ),
]


def default_time(due: datetime | None, now: datetime) -> datetime:
    """The time a prediction without ``at`` is for: the expected surfacing when it lies ahead,
    else the coming whole hour (so that the answers of one hour are one cached answer)."""
    if due is not None and due > now:
        return due
    hour = now.replace(minute=0, second=0, microsecond=0)
    return hour if hour == now else hour + timedelta(hours=1)


@router.get(
    "/drifters/{drifter_id}/prediction", response_model=PredictionOut, responses=problem_responses(404, 409, 422, 503)
)
def get_prediction(
    drifter_id: DrifterIdPath, session: ReadSessionDep, services: ServicesDep, at: At = None
) -> dict[str, Any]:
    """Where the drifter will be (or is) at each time: the most likely cell, the mean position,
    the 50 % and 90 % regions with their outline and area, the probability of having left the
    domain and the metastable region, propagated through the model from the drifter's latest
    surfacing fix (cached per drifter and model version). 422 for a time before the fix, or past
    what the validity policy and the longest horizon allow."""
    if not at:
        at = [default_time(get_drifter(session, drifter_id).due_at(), datetime.now(UTC))]
    settings = services.settings
    return predict_drifter(
        session, services.registry, services.predictions, drifter_id, at,
        validity=settings.validity, max_horizon_s=settings.prediction_max_horizon_s,
    )


@router.patch(
    "/drifters/{drifter_id}", response_model=DrifterOut, responses=problem_responses(400, 404, 413, 422)
)
def update_drifter(
    drifter_id: DrifterIdPath, body: DrifterUpdate, session: SessionDep, services: ServicesDep
) -> DrifterOut:
    """Set the drifter's expected surfacing interval (null to clear it): without a log within
    the interval plus the grace (``DRIFTLOC_OVERDUE_GRACE_S``) it is overdue."""
    row = get_drifter(session, drifter_id)
    row.surfacing_interval_s = body.surfacing_interval_s
    session.commit()
    return DrifterOut.from_row(row, services.settings.overdue_grace_s)
