"""A drifter's predicted position from its latest surfacing fix (:func:`predict_drifter`) and
the per-process cache of the answers (:class:`PredictionCache`).

The start is the end of the drifter's last track (``drifters.last_*``: the surfacing fix when its
log had one), spread over the fix's ``accuracy_m`` (from the stored log; default half a cell).
The model is the newest active model that covers the fix at the log's depth and time (the registry's
:meth:`~service.storage.registry.ModelRegistry.pick`: a rebuild from a newer forecast cycle wins),
else the model that localized the log. Times past the model's forecast follow the service's
validity policy (``DRIFTLOC_VALIDITY``: hold the last matrix, or refuse), and no time may lie more
than ``prediction_max_horizon_s`` after the fix.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.errors import NoMatchingModel, NoPrediction, PredictionTimeInvalid
from service.storage.drifters import get_drifter
from service.storage.registry import ModelRegistry
from service.storage.tables import Log, LogStatus, ModelRecord

#: most times one request may ask for
MAX_TIMES = 24
#: answers kept per process
CACHE_SIZE = 256


@dataclass(frozen=True)
class LatestFix:
    """Where and when a drifter last surfaced: the end of its last track."""

    drifter_id: str
    log_pk: int
    log_id: str
    time: datetime  #: aware UTC
    lat: float
    lon: float
    accuracy_m: float | None
    depth_m: float
    model_id: str | None  #: the model that localized the log


def latest_fix(session: Session, drifter_id: str) -> LatestFix:
    """The drifter's latest surfacing fix.

    Raises:
        DrifterNotFound: no such drifter.
        NoPrediction: no localized log yet.
    """
    drifter = get_drifter(session, drifter_id)
    row = None
    if drifter.last_log_id is not None and drifter.last_time is not None:
        row = session.scalars(
            select(Log).where(Log.drifter_id == drifter_id, Log.log_id == drifter.last_log_id, Log.status == LogStatus.done)
        ).first()
    if row is None or drifter.last_lat is None or drifter.last_lon is None:
        raise NoPrediction(f"drifter {drifter_id!r} has no localized log yet: there is no fix to predict from")
    return LatestFix(
        drifter_id=drifter_id,
        log_pk=row.id,
        log_id=row.log_id,
        time=drifter.last_time.astimezone(UTC),
        lat=float(drifter.last_lat),
        lon=float(drifter.last_lon),
        accuracy_m=_end_accuracy_m(row.raw),
        depth_m=float(row.depth_m),
        model_id=row.model_id,
    )


def _end_accuracy_m(raw: str) -> float | None:
    """``end.accuracy_m`` of a stored log's JSON, if it gives one."""
    try:
        end = json.loads(raw).get("end") or {}
        value = end.get("accuracy_m")
        return None if value is None else float(value)
    except (ValueError, AttributeError, TypeError):
        return None


def prediction_model(session: Session, registry: ModelRegistry, fix: LatestFix) -> ModelRecord:
    """The model a prediction from ``fix`` runs on (see the module docs).

    Raises:
        NoPrediction: no active model covers the fix and the log's model is gone.
    """
    try:
        return registry.pick(session, lon=fix.lon, lat=fix.lat, depth=fix.depth_m, when=fix.time)
    except NoMatchingModel as exc:
        record = session.get(ModelRecord, fix.model_id) if fix.model_id else None
        if record is None:
            raise NoPrediction(f"no model to predict drifter {fix.drifter_id!r} from its last fix: {exc.detail}") from exc
        return record


class PredictionCache:
    """Bounded, thread-safe LRU of prediction answers keyed by drifter, start (its log), model
    version (id, checksum), times and policy: a new log or a new model asks afresh."""

    def __init__(self, maxsize: int = CACHE_SIZE) -> None:
        self.maxsize = maxsize
        self._items: OrderedDict[tuple[Any, ...], dict[str, Any]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple[Any, ...]) -> dict[str, Any] | None:
        with self._lock:
            hit = self._items.get(key)
            if hit is not None:
                self._items.move_to_end(key)
            return hit

    def put(self, key: tuple[Any, ...], value: dict[str, Any]) -> None:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.maxsize:
                self._items.popitem(last=False)

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)


def check_times(fix: LatestFix, times: Sequence[datetime], max_horizon_s: float) -> list[datetime]:
    """The requested times as aware UTC datetimes.

    Raises:
        PredictionTimeInvalid: none or too many, one before the fix or more than
            ``max_horizon_s`` after it.
    """
    if not times:
        raise PredictionTimeInvalid("give at least one time to predict at (at=...)")
    if len(times) > MAX_TIMES:
        raise PredictionTimeInvalid(f"at most {MAX_TIMES} times per request, got {len(times)}")
    out = [t.astimezone(UTC) if t.tzinfo else t.replace(tzinfo=UTC) for t in times]
    latest = fix.time + timedelta(seconds=max_horizon_s)
    for t in out:
        if t < fix.time:
            raise PredictionTimeInvalid(
                f"{t.isoformat()} is before the drifter's last fix at {fix.time.isoformat()}: a prediction runs "
                "forward from the last fix"
            )
        if t > latest:
            raise PredictionTimeInvalid(
                f"{t.isoformat()} is more than {max_horizon_s / 86400:g} days after the drifter's last fix at "
                f"{fix.time.isoformat()} (the longest prediction this service makes)"
            )
    return out


def predict_drifter(
    session: Session,
    registry: ModelRegistry,
    cache: PredictionCache | None,
    drifter_id: str,
    times: Sequence[datetime],
    *,
    validity: str = "hold",
    max_horizon_s: float = 30 * 86400.0,
) -> dict[str, Any]:
    """The prediction document of a drifter at ``times`` (the fields of
    :meth:`driftloc.predict.Forecast.to_dict` with the regions' MultiPolygons, plus
    ``drifter_id`` and ``log_id``), from the cache when asked before.

    Raises:
        DrifterNotFound, NoPrediction, PredictionTimeInvalid, ModelUnavailable.
    """
    from driftloc.predict import PredictionTimeError, fix_start, predict_model

    fix = latest_fix(session, drifter_id)
    when = check_times(fix, times, max_horizon_s)
    record = prediction_model(session, registry, fix)
    key = (drifter_id, fix.log_pk, fix.time, record.id, record.checksum, tuple(when), validity)
    if cache is not None and (hit := cache.get(key)) is not None:
        return hit
    session.rollback()  # no transaction held while the model loads and the prediction runs
    model = registry.load(record).model
    try:
        start = fix_start(model.chain, fix.lat, fix.lon, fix.time, accuracy_m=fix.accuracy_m)
        forecast = predict_model(model, start, when, validity=validity)
    except PredictionTimeError as exc:
        raise PredictionTimeInvalid(str(exc)) from exc
    doc = {"drifter_id": drifter_id, "log_id": fix.log_id, **forecast.to_dict(cells=False, polygons=True)}
    if cache is not None:
        cache.put(key, doc)
    return doc
