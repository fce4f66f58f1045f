"""Watch mode: look at a forecast source every so often and queue ``rebuild`` jobs for its new
files. The source is a directory, an S3 prefix in NOAA's OFS layout or a THREDDS catalogue
(:mod:`service.jobs.sources`); remote files are fetched into the cache as they are found.

Each new file queues one job: by default a model of that file alone; with ``series``, one
time-varying model of the whole watched series (every file listed now, each time from the
newest cycle: :mod:`driftloc.roms.series`), so the registry holds a chain over the archive the
source shows, whose records an upload spanning several days uses.

A file is new when its (path, sha256) is not in the ``forecast_files`` table; its row and its job
are inserted in one transaction and the unique constraint on (path, sha256) decides between two
watchers, so every file is queued exactly once, also across restarts. A file whose content changes
is a new file. Files modified less than ``settle_s`` ago are left for the next look (a forecast
still being copied in); hidden files (``.name``, e.g. a copy in progress renamed at the end) are
never taken (directories only: S3 objects and catalogue datasets appear whole).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from service.jobs.queue import enqueue
from service.jobs.rebuild import KIND, ForecastReading, RebuildPayload, plan
from service.jobs.sources import DirectorySource, ForecastSource, Found, forecast_source
from service.storage.engine import dialect_insert
from service.storage.tables import ForecastFile, Job
from service.storage.types import utcnow

log = logging.getLogger(__name__)


@dataclass
class Watcher:
    """Queues rebuilds of the new forecast files of ``directory`` (a directory, or any source
    :func:`~service.jobs.sources.forecast_source` names; see the module docstring)."""

    sessions: sessionmaker[Session]
    directory: Path | str | ForecastSource
    depths: Sequence[float]
    dt: float
    validity_s: float
    max_attempts: int = 3
    settle_s: float = 10.0
    series: bool = False
    lookback_days: int | None = 2
    match: str = "*.nc"
    #: how the files are read (reader, separate grid file, time origin); the grid file is not a forecast
    reading: ForecastReading = field(default_factory=ForecastReading)
    #: files already seen by this process, by location and stamp: not hashed (fetched) again
    _known: dict[str, str] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.directory, (str, Path)):
            self.directory = forecast_source(self.directory, lookback_days=self.lookback_days, match=self.match)

    @property
    def source(self) -> ForecastSource:
        assert not isinstance(self.directory, (str, Path))
        return self.directory

    def scan(self) -> list[Job]:
        """Look once; the jobs queued for new files."""
        queued: list[Job] = []
        now = utcnow().timestamp()
        listing = self.source.listing()
        shared: Job | None = None  # with series: one job for all the new files of this look
        listing = [f for f in listing if not self._is_grid(f)]
        with self.sessions() as session:
            for found in listing:
                if self._known.get(found.location) == found.stamp and found.stamp:
                    continue
                if found.modified is not None and now - found.modified < self.settle_s:
                    continue
                job = self._queue(session, found, self.source.digest(found), listing, shared)
                self._known[found.location] = found.stamp
                if job is not None and job is not shared:
                    queued.append(job)
                    shared = job if self.series else None
        return queued

    def _is_grid(self, found: Found) -> bool:
        grid = self.reading.grid
        if grid is None:
            return False
        if isinstance(self.source, DirectorySource):
            return Path(found.location).resolve() == Path(grid).expanduser().resolve()
        return found.location == grid

    def _payload(self, found: Found, listing: Sequence[Found]) -> RebuildPayload:
        files = [f.location for f in listing] if self.series else [found.location]
        if isinstance(self.source, DirectorySource):
            base = plan(
                files[0],
                forecast_dir=self.source.directory,
                depths=self.depths,
                dt=self.dt,
                validity_s=self.validity_s,
                reading=self.reading,
            )
            return base.model_copy(update={"files": files, "series": self.series})
        return RebuildPayload(
            files=files,
            depths=sorted(set(self.depths)),
            dt=self.dt,
            validity_s=self.validity_s,
            series=self.series,
            reading=self.reading,
        )

    def _queue(
        self, session: Session, found: Found, digest: str, listing: Sequence[Found], shared: Job | None
    ) -> Job | None:
        """Record ``found`` and queue its job (or attach it to ``shared``, a series job of this
        look that already covers it); the job, ``None`` when it was known."""
        path = found.location
        seen = session.scalar(
            select(ForecastFile.id).where(ForecastFile.path == str(path), ForecastFile.sha256 == digest)
        )
        if seen is not None:
            session.commit()
            return None
        if shared is not None:
            job = shared
        else:
            payload = self._payload(found, listing)
            job = enqueue(session, KIND, payload.model_dump(mode="json"), max_attempts=self.max_attempts, commit=False)
        inserted = session.execute(
            dialect_insert(session, ForecastFile)
            .values(path=str(path), sha256=digest, size=found.size, seen_at=utcnow(), job_id=job.id)
            .on_conflict_do_nothing(index_elements=[ForecastFile.path, ForecastFile.sha256])
            .returning(ForecastFile.id)
        ).scalar_one_or_none()
        if inserted is None:  # another watcher queued it first
            session.rollback()
            return None
        session.commit()
        if job is shared:
            return job
        session.expunge(job)  # keep it loaded whatever the next file's transaction does
        log.info("new forecast %s (sha256 %s...): queued rebuild job %d", path, digest[:12], job.id)
        return job

    def run(self, every_s: float, stop: threading.Event, after_scan: Callable[[], object] | None = None) -> None:
        """Scan every ``every_s`` seconds until ``stop`` is set; ``after_scan`` runs after each
        look (e.g. a worker draining the queue in this process)."""
        log.info("watching %s every %g s", self.source.describe(), every_s)
        while not stop.is_set():
            try:
                self.scan()
                if after_scan is not None:
                    after_scan()
            except Exception:  # a bad moment (database away, file vanished) must not end the watch
                log.exception("watching %s failed; trying again in %g s", self.source.describe(), every_s)
            stop.wait(every_s)
