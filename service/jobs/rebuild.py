"""Model rebuilds from forecasts (every reader's files: ROMS, CROCO, CF): the ``rebuild`` job.

A rebuild builds one model per (forecast file, depth) with :func:`driftloc.build.build_model`,
each into a new versioned directory ``<model dir>/<file stem>-<depth>m/v<UTC time>-<random>/``
(written atomically by ``driftloc.model.save_model``), then in the worker process:

1. registers it (every checksum verified) as ``active``: from that commit on, logs whose start it
   covers pick it (the newest valid window wins), while until then the previous model served them;
2. deactivates older active models it supersedes (same depth and step, region and valid window
   inside the new model's), so a rebuilt forecast replaces its earlier build;
3. reprocesses the logs stored ``unmatched`` whose start, depth and date it covers, with
   :func:`service.ingest.pipeline.reprocess_log`.

The builds of many pairs run in parallel on Dask (:class:`DaskBuilder`: a ``LocalCluster`` of
processes by default, or an existing scheduler); registration and reprocessing stay in the worker,
which owns the database. A pair whose build fails is reported with its error; the others still
activate. Pairs done by an earlier attempt of the job are not built again.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

from pydantic import BaseModel, Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from driftloc.build import build_model, default_name
from driftloc.errors import DriftlocError
from service.errors import InvalidInput, ServiceError
from service.ingest.pipeline import IngestOptions, reprocess_outcome
from service.jobs.queue import enqueue
from service.jobs.schemas import RebuildRequest
from service.jobs.worker import JobContext, JobFailed
from service.services import Services
from service.settings import Settings
from service.storage.registry import ModelRegistry, expand_user
from service.storage.tables import Job, Log, LogStatus, ModelRecord, ModelStatus
from service.storage.types import utcnow

log = logging.getLogger(__name__)

KIND = "rebuild"
FORECAST_SUFFIXES = (".nc", ".nc4", ".cdf", ".netcdf")
_BBOX_TOLERANCE_DEG = 1e-6


# ------------------------------------------------------------------------------------- the plan


class ForecastReading(BaseModel):
    """How a job's forecast files are read (:mod:`driftloc.readers`): every field may be left
    out (the reader is then picked from each file's content)."""

    reader: str | None = Field(None, description="forecast reader: roms, croco or cf (default: from the file)")
    grid: str | None = Field(None, description="separate grid file (CROCO *_grd.nc, ROMS without coordinates)")
    time_origin: str | None = Field(None, description="calendar origin of a time axis since initialization (ISO)")


class RebuildPayload(BaseModel):
    """A rebuild job's payload: the forecast files (absolute paths or URLs) and the depths to
    build; with ``series``, one time-varying model of all the files per depth (each time from
    the newest cycle), else one model per file and depth."""

    files: list[str] = Field(min_length=1)
    depths: list[float] = Field(min_length=1)
    dt: float = Field(gt=0)
    validity_s: float = Field(ge=0)
    series: bool = False
    reading: ForecastReading = Field(default_factory=lambda: ForecastReading())

    def pairs(self) -> list[tuple[tuple[str, ...], float]]:
        if self.series:
            return [(tuple(self.files), d) for d in self.depths]
        return [((f,), d) for f in self.files for d in self.depths]


def pair_key(roms: str, depth: float) -> str:
    return f"{roms}@{depth:g}m"


def series_label(files: Sequence[str]) -> str:
    """How a build's input is named in results: the file, or ``first .. last (n files)``."""
    return files[0] if len(files) == 1 else f"{files[0]} .. {files[-1]} ({len(files)} files)"


def forecast_files(path: Path) -> list[Path]:
    """``path`` itself, or the forecast files (by suffix, not hidden) directly in a directory."""
    if path.is_file():
        return [path]
    if path.is_dir():
        return sorted(
            p
            for p in path.iterdir()
            if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in FORECAST_SUFFIXES
        )
    return []


def plan(
    roms: str,
    *,
    forecast_dir: Path,
    depths: Sequence[float],
    dt: float,
    validity_s: float,
    confine: bool = False,
    reading: ForecastReading | None = None,
) -> RebuildPayload:
    """The payload for rebuilding from ``roms`` (a file or a directory of forecast files, absolute
    or relative to ``forecast_dir``; with ``confine``, it must lie inside ``forecast_dir``);
    :class:`InvalidInput` when it holds no forecast file."""
    base = forecast_dir.resolve()
    try:
        where = (base / expand_user(roms)).resolve()  # an absolute roms replaces base
        if confine and not where.is_relative_to(base):
            raise InvalidInput(f"cannot rebuild from {roms[:200]!r}: not inside the forecast directory {base}")
        files = forecast_files(where)
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte, no permission ...
        raise InvalidInput(f"cannot rebuild from {roms[:200]!r}: {exc.__class__.__name__}") from exc
    if not files:
        kind = (
            "directory has no forecast files (" + ", ".join(FORECAST_SUFFIXES) + ")"
            if where.is_dir()
            else "no such file or directory"
        )
        raise InvalidInput(f"cannot rebuild from {where}: {kind}")
    reading = reading or ForecastReading()
    if reading.grid is not None:
        grid = _inside(reading.grid, base, confine, "grid file")
        if not grid.is_file():
            raise InvalidInput(f"grid file {grid} does not exist")
        reading = reading.model_copy(update={"grid": str(grid)})
        files = [f for f in files if f.resolve() != grid]  # a directory holding its grid file
    return RebuildPayload(
        files=[str(f) for f in files], depths=sorted(set(depths)), dt=dt, validity_s=validity_s, reading=reading
    )


def _utc_iso(t: datetime | None) -> str | None:
    """``t`` as ISO-8601 UTC without offset (naive times are UTC), ``None`` kept."""
    if t is None:
        return None
    if t.tzinfo is not None:
        t = t.astimezone(UTC).replace(tzinfo=None)
    return t.isoformat()


def _inside(name: str, base: Path, confine: bool, what: str) -> Path:
    """``name`` resolved against ``base``; with ``confine`` it must lie inside it."""
    try:
        where = (base / expand_user(name)).resolve()
    except (OSError, ValueError) as exc:
        raise InvalidInput(f"cannot use {what} {name[:200]!r}: {exc.__class__.__name__}") from exc
    if confine and not where.is_relative_to(base):
        raise InvalidInput(f"cannot use {what} {name[:200]!r}: not inside the forecast directory {base}")
    return where


def queue(
    session: Session,
    settings: Settings,
    request: RebuildRequest,
    *,
    claimed_by: str | None = None,
    confine: bool = True,
) -> Job:
    """Plan ``request`` (the settings fill in what it leaves out; with ``confine``, as for HTTP,
    only forecasts inside the forecast directory) and queue its job."""
    payload = plan(
        request.roms,
        confine=confine,
        forecast_dir=settings.forecast_dir,
        depths=request.depths or settings.rebuild_depths,
        dt=request.dt or settings.rebuild_dt_s,
        validity_s=settings.rebuild_validity_s if request.validity_s is None else request.validity_s,
        reading=ForecastReading(reader=request.reader, grid=request.grid, time_origin=_utc_iso(request.time_origin)),
    )
    return enqueue(
        session, KIND, payload.model_dump(mode="json"), max_attempts=settings.job_max_attempts, claimed_by=claimed_by
    )


# ------------------------------------------------------------------------------------- building


@dataclass(frozen=True)
class BuildTask:
    """One model to build; plain data, so it travels to a Dask worker. ``files`` of more than
    one file (a series) build a time-varying model."""

    files: tuple[str, ...]
    depth: float
    dt: float
    validity_s: float
    out: str
    reader: str | None = None
    grid: str | None = None
    time_origin: str | None = None

    @property
    def roms(self) -> str:
        return series_label(self.files)

    @property
    def key(self) -> str:
        return pair_key(self.roms, self.depth)


@dataclass(frozen=True)
class BuildOutcome:
    task: BuildTask
    path: str | None = None
    error: str | None = None
    permanent: bool = False  #: the input is at fault: building again would fail again


def build_one(task: BuildTask) -> BuildOutcome:
    """Build one model (anywhere: in a Dask worker or in process). Errors are returned, not
    raised, so every outcome reaches the worker whatever the exception's picklability."""
    try:
        series = len(task.files) > 1
        model = build_model(
            list(task.files) if series else task.files[0],
            out=task.out,
            depth=task.depth,
            dt=task.dt,
            validity_s=task.validity_s,
            time_varying=series,
            name=f"{default_name(task.files[-1], task.depth)}-series" if series else None,
            log=log.info,
            reader=task.reader,
            grid=task.grid,
            time_origin=task.time_origin,
        )
        return BuildOutcome(task, path=str(model.path))
    except DriftlocError as exc:
        return BuildOutcome(task, error=str(exc), permanent=True)
    except Exception as exc:
        log.exception("building %s failed", task.key)
        return BuildOutcome(task, error=f"{type(exc).__name__}: {exc}")


def artifact_dir(model_dir: Path, roms: str, depth: float) -> Path:
    """A new versioned directory for the model of ``roms`` at ``depth``."""
    version = f"v{utcnow():%Y%m%dT%H%M%S%fZ}-{uuid.uuid4().hex[:6]}"
    return model_dir / default_name(roms, depth) / version


class Builder(Protocol):
    def run(self, tasks: Sequence[BuildTask]) -> Iterator[BuildOutcome]:
        """Build every task; outcomes in the order they finish."""
        ...

    def close(self) -> None: ...


class InlineBuilder:
    """Builds one task after the other in this process (no Dask)."""

    def run(self, tasks: Sequence[BuildTask]) -> Iterator[BuildOutcome]:
        for task in tasks:
            yield build_one(task)

    def close(self) -> None:
        pass


class DaskBuilder:
    """Builds tasks in parallel on Dask: an existing scheduler (``tcp://host:port``), or a
    ``LocalCluster`` started on first use (``processes=False``: threads of this process)."""

    def __init__(self, scheduler: str | None = None, *, n_workers: int | None = None, processes: bool = True) -> None:
        self.scheduler = scheduler
        self.n_workers = n_workers
        self.processes = processes
        self._client: Any = None
        self._cluster: Any = None
        self._scratch: str | None = None

    def _get_client(self) -> Any:
        if self._client is None:
            from distributed import Client, LocalCluster

            if self.scheduler:
                self._client = Client(self.scheduler)
            else:
                # its scratch space in a new private directory (Dask's default is the fixed
                # name dask-scratch-space in the shared /tmp)
                self._scratch = tempfile.mkdtemp(prefix="driftloc-dask-")
                self._cluster = LocalCluster(
                    n_workers=self.n_workers,
                    threads_per_worker=1 if self.processes else 2,
                    processes=self.processes,
                    dashboard_address=None,
                    local_directory=self._scratch,
                )
                self._client = Client(self._cluster)
            log.info("building on Dask: %s", self._client)
        return self._client

    def run(self, tasks: Sequence[BuildTask]) -> Iterator[BuildOutcome]:
        if not tasks:
            return
        from distributed import as_completed

        client = self._get_client()
        futures = client.map(build_one, list(tasks), pure=False)
        by_future = dict(zip(futures, tasks, strict=True))
        for future in as_completed(futures):
            try:
                yield future.result()
            except Exception as exc:  # the Dask worker died (KilledWorker) or the task was lost
                yield BuildOutcome(by_future[future], error=f"{type(exc).__name__}: {exc}")

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)
        self._client = self._cluster = self._scratch = None


def make_builder(scheduler: str | None, n_workers: int | None = None) -> Builder:
    """``None``: a LocalCluster of processes; ``"threads"``: a LocalCluster of threads;
    ``"inline"``: no Dask; anything else: the address of a running Dask scheduler."""
    if scheduler == "inline":
        return InlineBuilder()
    if scheduler == "threads":
        return DaskBuilder(n_workers=n_workers or 1, processes=False)
    return DaskBuilder(scheduler, n_workers=n_workers)


# ------------------------------------------------------------------------------------- activation


class ReprocessCounts(BaseModel):
    done: int = 0
    unmatched: int = 0
    failed: int = 0
    busy: int = 0  #: held by a request processing it right now


class BuiltModel(BaseModel):
    roms: str
    depth: float
    model_id: str
    artifact_path: str
    superseded: list[str] = Field(description="older models this one deactivated")
    reprocessed: ReprocessCounts


class BuildFailure(BaseModel):
    roms: str
    depth: float
    error: str


class RebuildResult(BaseModel):
    built: list[BuiltModel] = []
    failed: list[BuildFailure] = []


def _contains(outer: ModelRecord, inner: ModelRecord) -> bool:
    eps = _BBOX_TOLERANCE_DEG
    region = (
        outer.lon_min - eps <= inner.lon_min
        and inner.lon_max <= outer.lon_max + eps
        and outer.lat_min - eps <= inner.lat_min
        and inner.lat_max <= outer.lat_max + eps
    )
    starts = outer.valid_from is None or (inner.valid_from is not None and outer.valid_from <= inner.valid_from)
    ends = outer.valid_to is None or (inner.valid_to is not None and inner.valid_to <= outer.valid_to)
    return region and starts and ends


def supersede(session: Session, new: ModelRecord) -> list[str]:
    """Deactivate the older active models ``new`` replaces everywhere and always (same depth and
    step, region and valid window inside ``new``'s); their ids."""
    older = session.scalars(
        select(ModelRecord).where(
            ModelRecord.status == ModelStatus.active,
            ModelRecord.id != new.id,
            ModelRecord.depth == new.depth,
            ModelRecord.dt == new.dt,
            ModelRecord.registered_at <= new.registered_at,
        )
    ).all()
    gone = [m for m in older if _contains(new, m)]
    for m in gone:
        m.status = ModelStatus.inactive
    session.commit()
    return [m.id for m in gone]


def activate(session: Session, registry: ModelRegistry, path: str) -> tuple[ModelRecord, list[str]]:
    """Register the artifact at ``path`` as active, then retire the models it supersedes (the
    new one already wins every log it covers, so no log meets a gap in between)."""
    record, _ = registry.register(session, path)
    return record, supersede(session, record)


def unmatched_for(session: Session, record: ModelRecord, *, after_id: int, limit: int) -> list[Log]:
    """Stored ``unmatched`` logs whose start, depth and date ``record`` covers (by id)."""
    stmt = select(Log).where(
        Log.status == LogStatus.unmatched,
        Log.id > after_id,
        Log.depth_m == record.depth,
        Log.start_lon >= record.lon_min,
        Log.start_lon <= record.lon_max,
        Log.start_lat >= record.lat_min,
        Log.start_lat <= record.lat_max,
    )
    if record.valid_from is not None:
        stmt = stmt.where(Log.start_time >= record.valid_from)
    if record.valid_to is not None:
        stmt = stmt.where(Log.start_time <= record.valid_to)
    return list(session.scalars(stmt.order_by(Log.id).limit(limit)))


def reprocess_unmatched(
    session: Session,
    registry: ModelRegistry,
    record: ModelRecord,
    *,
    options: IngestOptions,
    batch: int = 200,
) -> ReprocessCounts:
    """Match again every ``unmatched`` log ``record`` covers (each through the ingest path)."""
    counts = ReprocessCounts()
    last = 0
    while rows := unmatched_for(session, record, after_id=last, limit=batch):
        session.commit()
        for row in rows:
            last = row.id
            outcome = reprocess_outcome(session, registry, row, options=options, context="reprocessing")
            setattr(counts, outcome, getattr(counts, outcome) + 1)
    session.commit()
    return counts


# ------------------------------------------------------------------------------------- the job


class RebuildJob:
    """The ``rebuild`` job handler: build on the builder, activate, reprocess, report."""

    def __init__(self, services: Services, builder: Builder) -> None:
        self.services = services
        self.builder = builder

    def __call__(self, ctx: JobContext) -> dict[str, Any]:
        payload = RebuildPayload.model_validate(ctx.payload)
        result = RebuildResult.model_validate(ctx.previous_result or {})
        result.failed = []  # failures of an earlier attempt are tried again
        done = {pair_key(b.roms, b.depth) for b in result.built}
        model_dir = self.services.registry.model_dir
        tasks = [
            BuildTask(
                files=f,
                depth=d,
                dt=payload.dt,
                validity_s=payload.validity_s,
                out=str(artifact_dir(model_dir, f[-1], d)),
                **payload.reading.model_dump(),
            )
            for f, d in payload.pairs()
            if pair_key(series_label(f), d) not in done
        ]
        total = len(payload.pairs())
        ctx.report(len(done) / total, result.model_dump(mode="json"))
        permanent = True
        for outcome in self.builder.run(tasks):
            if outcome.path is not None:
                try:
                    result.built.append(self._activate(outcome))
                except ServiceError as exc:  # e.g. the artifact fails verification
                    outcome = BuildOutcome(outcome.task, error=exc.detail, permanent=exc.status < 500)
            if outcome.error is not None:
                log.warning("job %d: %s failed: %s", ctx.job_id, outcome.task.key, outcome.error)
                result.failed.append(
                    BuildFailure(roms=outcome.task.roms, depth=outcome.task.depth, error=outcome.error)
                )
                permanent &= outcome.permanent
            ctx.report((len(result.built) + len(result.failed)) / total, result.model_dump(mode="json"))
        out = result.model_dump(mode="json")
        if result.failed:
            raise JobFailed(
                "; ".join(f"{pair_key(f.roms, f.depth)}: {f.error}" for f in result.failed),
                retry=not permanent,
                result=out,
            )
        return out

    def _activate(self, outcome: BuildOutcome) -> BuiltModel:
        services = self.services
        assert outcome.path is not None
        with services.sessions() as session:
            record, superseded = activate(session, services.registry, outcome.path)
            counts = reprocess_unmatched(session, services.registry, record, options=services.ingest_options)
        log.info(
            "model %s (%s) active from %s to %s; superseded %s; reprocessed %s",
            record.id,
            outcome.task.key,
            record.valid_from,
            record.valid_to,
            superseded or "none",
            counts.model_dump(),
        )
        return BuiltModel(
            roms=outcome.task.roms,
            depth=outcome.task.depth,
            model_id=record.id,
            artifact_path=record.artifact_path,
            superseded=superseded,
            reprocessed=counts,
        )
