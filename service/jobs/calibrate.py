"""Learning from the fleet: the ``calibrate`` job (issue 15).

A calibration takes the logs the service has stored and localized with one model whose upload
carried a surfacing fix (``end``), and runs :func:`driftloc.calibration.calibrate_model`
on them, the function behind ``driftloc calibrate`` (maximum likelihood of ``r`` and the compass
accuracy ``q`` over a grid, the chain rebuilt per ``r`` from the model's ROMS source: the files
it names in the forecast directory, checked by their sha256, or the files the job was given; a
seeded share of the logs held back to measure the gain). In the worker process it then

1. saves the new model version (the fitted ``r`` in its chain, ``q`` as its ``compass_q``, the fit
   in its ``calibration`` metadata) into a new versioned directory of the model directory;
2. registers it as ``active`` and deactivates the models it supersedes, the calibrated one among
   them (the same region, depth, step and window: :func:`service.jobs.rebuild.activate`), so
   uploads from then on are localized with the fitted parameters;
3. reports in the job's result the logs used and skipped, ``r`` and ``q`` before and after, and
   on the held-back logs the mean log-likelihood per log and the median distance from the end
   fix of the track localized without it, before and after.

Which stored logs it takes: status ``done`` with that model, an end fix, and what
:func:`~driftloc.calibration.calibrate_logs` reads: sector readings (``compass``) at the
model's step, referenced to true north. Heading logs and magnetic or multi-step sector logs are
skipped and counted by reason (the likelihood of ``calibrate_logs`` is the sector emission's).
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from driftloc.build import default_name
from driftloc.calibration import calibrate_model, unusable
from driftloc.log import CompassLog
from driftloc.model import META_FILE, ModelMeta, load_model, save_model, sha256_file
from service.jobs.queue import enqueue
from service.jobs.rebuild import activate
from service.jobs.schemas import CalibrateRequest
from service.jobs.worker import JobContext, JobFailed
from service.services import Services
from service.settings import Settings
from service.storage.registry import ModelRegistry
from service.storage.tables import Job, Log, LogStatus

log = logging.getLogger(__name__)

KIND = "calibrate"
#: fewer usable logs than this cannot be split into fitted and held-back ones
MIN_LOGS = 2


class CalibratePayload(BaseModel):
    """A calibration job's payload: the model, the ROMS file(s) to rebuild its chain from
    (``None``: the model's own source) and the arguments of ``calibrate_model`` (``None``: its
    defaults, those of ``driftloc calibrate``)."""

    model_id: str = Field(min_length=1)
    roms: list[str] | None = None
    r_values: list[float] | None = Field(default=None, min_length=1)
    q_values: list[float] | None = Field(default=None, min_length=1)
    holdout: float | None = Field(default=None, ge=0, lt=1)
    seed: int | None = None

    def options(self) -> dict[str, Any]:
        """The keyword arguments of ``calibrate_model`` it sets."""
        return self.model_dump(include={"r_values", "q_values", "holdout", "seed"}, exclude_none=True)


def payload_of(request: CalibrateRequest, model_id: str, roms: Sequence[str] | None = None) -> CalibratePayload:
    """The payload of ``request`` for ``model_id`` (what it leaves out: ``calibrate_model``'s
    defaults)."""
    return CalibratePayload(model_id=model_id, roms=list(roms) if roms else None, **request.model_dump())


def queue(
    session: Session,
    settings: Settings,
    registry: ModelRegistry,
    model_id: str,
    request: CalibrateRequest,
    *,
    roms: Sequence[str] | None = None,
    claimed_by: str | None = None,
) -> Job:
    """Queue the calibration of registered model ``model_id``
    (:class:`~service.errors.ModelNotFound` when there is none)."""
    registry.get(session, model_id)
    payload = payload_of(request, model_id, roms)
    return enqueue(
        session, KIND, payload.model_dump(mode="json"), max_attempts=settings.job_max_attempts, claimed_by=claimed_by
    )


# ------------------------------------------------------------------------------------- the logs


def stored_logs(session: Session, model_id: str, dt: float) -> tuple[list[CompassLog], dict[str, int]]:
    """The logs localized with ``model_id`` (stored ``done``) that can calibrate it, oldest
    first, and how many were skipped for each reason (:func:`driftloc.calibration.unusable`)."""
    rows = session.scalars(
        select(Log.raw).where(Log.model_id == model_id, Log.status == LogStatus.done).order_by(Log.id)
    ).all()
    logs: list[CompassLog] = []
    skipped: dict[str, int] = {}
    for raw in rows:
        try:
            compass_log = CompassLog.model_validate_json(raw)
        except ValidationError:  # stored before a stricter parser: not a log any more
            reason: str | None = "no longer a valid log"
        else:
            reason = unusable(compass_log, dt)
        if reason is None:
            logs.append(compass_log)
        else:
            skipped[reason] = skipped.get(reason, 0) + 1
    return logs, skipped


def source_files(meta: ModelMeta, forecast_dir: Path, roms: Sequence[str] | None) -> list[str]:
    """The ROMS file(s) to rebuild the chain of the model of ``meta`` from: ``roms`` when given,
    else the files its source names (``meta.source``, comma-separated base names) in
    ``forecast_dir``; checked against the model's ``source_sha256`` (the file the model was built
    from, not another with the same name). :class:`JobFailed` (not retried) otherwise."""
    names = list(roms) if roms else [str(forecast_dir / n) for n in meta.source.split(",") if n]
    if not names:
        raise JobFailed(f"model {meta.model_id} does not name its ROMS source; give the file(s) to rebuild from")
    missing = [n for n in names if not Path(n).is_file()]
    if missing:
        raise JobFailed(
            f"the ROMS source of model {meta.model_id} is not there: {', '.join(missing)} (the forecast directory, "
            "or the files given)"
        )
    if meta.source_sha256:
        digests = [sha256_file(n) for n in names]
        digest = digests[0] if len(names) == 1 else hashlib.sha256("".join(digests).encode()).hexdigest()
        if digest != meta.source_sha256:
            raise JobFailed(
                f"{', '.join(names)} is not the ROMS source model {meta.model_id} was built from "
                f"(sha256 {digest[:12]}..., the model's {meta.source_sha256[:12]}...)"
            )
    return names


def job_artifact_dir(model_dir: Path, roms: str, depth: float, job_id: int) -> Path:
    """The directory of the version calibration job ``job_id`` makes (one per job: an attempt
    after an earlier one saved it registers that version again instead of another)."""
    return model_dir / default_name(roms, depth) / f"calibrate-job-{job_id}"


# ------------------------------------------------------------------------------------- the result


class Gain(BaseModel):
    before: float | None
    after: float | None
    gain: float | None = Field(description="after - before (log-likelihood: higher is better; km: lower is better)")


class CalibrationLogs(BaseModel):
    used: int
    fitted: int
    held_back: int
    skipped: dict[str, int] = Field(description="stored logs of the model left out, by reason")


class CalibrateResult(BaseModel):
    model_id: str = Field(description="the new model version")
    from_model: str
    artifact_path: str
    superseded: list[str] = Field(description="models the new version deactivated")
    logs: CalibrationLogs
    r: dict[str, float]
    q: dict[str, float]
    held_back_loglik_per_log: Gain
    held_back_final_km_without_end_fix: Gain


def _gain(before: float | None, after: float | None) -> Gain:
    return Gain(before=before, after=after, gain=None if before is None or after is None else after - before)


# ------------------------------------------------------------------------------------- the job


class CalibrateJob:
    """The ``calibrate`` job handler: the stored logs, ``calibrate_model``, a new active model
    version, the gain on the held-back logs."""

    def __init__(self, services: Services) -> None:
        self.services = services

    def __call__(self, ctx: JobContext) -> dict[str, Any]:
        payload = CalibratePayload.model_validate(ctx.payload)
        services = self.services
        with services.sessions() as session:
            record = services.registry.get(session, payload.model_id)
            path, checksum, dt = record.artifact_path, record.checksum, record.dt
            logs, skipped = stored_logs(session, record.id, dt)
        if len(logs) < MIN_LOGS:
            detail = ", ".join(f"{n} {why}" for why, n in sorted(skipped.items())) or "none stored"
            raise JobFailed(
                f"model {payload.model_id} has {len(logs)} stored log(s) with a surfacing fix that can calibrate it, "
                f"need at least {MIN_LOGS} (skipped: {detail})"
            )
        ctx.report(0.05, {"logs": {"used": len(logs), "skipped": skipped}})
        model = load_model(path, expected_checksum=checksum)
        roms = source_files(model.meta, services.settings.forecast_dir, payload.roms)
        out = job_artifact_dir(services.registry.model_dir, roms[-1], model.meta.depth, ctx.job_id)
        if (out / META_FILE).is_file():  # an earlier attempt of this job saved its version: that one
            log.info("job %d: attempt %d registers the version an earlier attempt saved, %s", ctx.job_id, ctx.attempt, out)
            fit = dict(load_model(out).meta.calibration or {})
        else:
            try:
                done = calibrate_model(model, roms[0] if len(roms) == 1 else roms, logs, **payload.options())
            except ValueError as exc:  # the logs, the grid or the model: calibrating again would fail again
                raise JobFailed(str(exc)) from exc
            ctx.report(0.9, {"logs": {"used": len(logs), "skipped": skipped}})
            save_model(done.model, out)  # atomic: the directory is there complete or not at all
            fit = done.record
        with services.sessions() as session:  # registering the same artifact again is a no-op
            new, superseded = activate(session, services.registry, str(out))
        # what an earlier attempt retired is retired already: its report keeps the list
        superseded = superseded or list((ctx.previous_result or {}).get("superseded", []))
        ctx.report(0.95, {"logs": {"used": len(logs), "skipped": skipped}, "model_id": new.id, "superseded": superseded})
        log.info(
            "job %d: model %s calibrated on %d logs into %s (r %s -> %s, q %s -> %s)",
            ctx.job_id,
            payload.model_id,
            len(fit["fitted_logs"]),
            new.id,
            fit["before"]["r"],
            fit["r"],
            fit["before"]["q"],
            fit["q"],
        )
        ll, km = fit["held_back_loglik_per_log"], fit["held_back_final_km_without_end_fix"]
        return CalibrateResult(
            model_id=new.id,
            from_model=payload.model_id,
            artifact_path=new.artifact_path,
            superseded=superseded,
            logs=CalibrationLogs(
                used=len(fit["fitted_logs"]) + len(fit["held_back_logs"]), fitted=len(fit["fitted_logs"]),
                held_back=len(fit["held_back_logs"]), skipped=skipped,
            ),
            r={"before": fit["before"]["r"], "after": fit["r"]},
            q={"before": fit["before"]["q"], "after": fit["q"]},
            held_back_loglik_per_log=_gain(ll["before"], ll["after"]),
            held_back_final_km_without_end_fix=_gain(km["before"], km["after"]),
        ).model_dump(mode="json")
