"""A model calibrated to a fleet's logs: its chain rebuilt from the ROMS source per ``r``, ``r``
and ``q`` fitted (:func:`~driftloc.calibration.fit.calibrate_logs`), and the new model version
carrying them with the record of the fit (``driftloc calibrate``, the service's calibration job).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from driftloc.calibration.fit import HOLDOUT, Q_GRID, R_GRID, LogFit, calibrate_logs

if TYPE_CHECKING:  # pragma: no cover
    from driftloc.log import CompassLog
    from driftloc.model import Model


def fit_record(fit: LogFit) -> dict[str, Any]:
    """JSON-ready record of a fit (the new model's ``calibration`` metadata; non-finite numbers
    as ``None``)."""

    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {
        "method": "maximum likelihood over a grid (forward likelihood with the end fix)",
        "r_values": list(fit.r_values),
        "q_values": list(fit.q_values),
        "log_likelihood": [[num(v) for v in row] for row in fit.log_likelihood.tolist()],
        "r": fit.best_r,
        "q": fit.best_q,
        "fitted_logs": list(fit.fitted),
        "held_back_logs": list(fit.held_back),
        "before": {"r": fit.base_r, "q": fit.base_q},
        "held_back_loglik_per_log": {"before": num(fit.held_loglik_before), "after": num(fit.held_loglik_after)},
        "held_back_final_km_without_end_fix": {
            "before": num(fit.held_final_km_before),
            "after": num(fit.held_final_km_after),
        },
    }


@dataclass(frozen=True, eq=False)
class CalibratedModel:
    """What :func:`calibrate_model` made: the fit, its JSON record (the new model's
    ``calibration`` metadata) and the new model version (not saved yet)."""

    fit: LogFit
    record: dict[str, Any]
    model: Model


def calibrate_model(
    model: Model,
    roms: str | Sequence[str],
    logs: Sequence[CompassLog],
    *,
    r_values: Sequence[float] = R_GRID,
    q_values: Sequence[float] = Q_GRID,
    holdout: float = HOLDOUT,
    seed: int = 0,
    base_q: float | None = None,
) -> CalibratedModel:
    """Fit ``r`` and ``q`` of ``model`` to ``logs`` (each with an end fix) by
    :func:`~driftloc.calibration.fit.calibrate_logs`, the chain rebuilt from ``roms`` (the ROMS
    file(s) the model was built from) with the model's own build options, and make the new model
    version carrying the fitted ``r``, ``q`` and the record of the fit.

    ``base_q``: the ``q`` the model was used with (default: its own calibrated one, else 0.8).
    Raises :class:`~driftloc.errors.DriftlocError` for a ``--time-mean`` model (its chain cannot
    be rebuilt per ``r`` here) and ``ValueError`` for unusable logs.
    """
    from driftloc.errors import DriftlocError
    from driftloc.model import make_model
    from driftloc.readers import read_layer

    meta = model.meta
    if meta.time_mean_window is not None:
        raise DriftlocError(
            "a --time-mean model cannot be rebuilt per r here; calibrate the frozen or time-varying build"
        )
    layer = read_layer(
        roms,
        depth=meta.depth,
        time=None if meta.time_varying else meta.frozen_time,
        reader=(meta.forecast or {}).get("reader"),  # the reader the model was built with, when recorded
    )
    if not meta.time_varying:
        layer = layer.select_record(0)
    options: dict[str, Any] = {
        "rule": meta.rule,
        "boundary": meta.boundary,
        "samples": meta.samples,
        "littoral": meta.littoral,
        "time_varying": meta.time_varying,
        "integrator": meta.integrator,
        "edges": meta.edges,
    }
    if not meta.time_varying and meta.valid_from and meta.valid_to:  # the frozen field's validity
        span = np.datetime64(meta.valid_to.rstrip("Z"), "s") - np.datetime64(meta.valid_from.rstrip("Z"), "s")
        options["validity_s"] = float(span / np.timedelta64(1, "s"))
    if base_q is None:
        base_q = meta.compass_q if meta.compass_q is not None else 0.8
    fit, chain = calibrate_logs(
        layer,
        meta.dt,
        logs,
        base_chain=model.chain,
        base_q=base_q,
        r_values=r_values,
        q_values=q_values,
        holdout=holdout,
        seed=seed,
        chain_options=options,
    )
    record = fit_record(fit)
    record["from_model"] = {"model_id": meta.model_id, "checksum": model.checksum}
    new = make_model(
        chain,
        name=meta.name,
        source=meta.source,
        source_sha256=meta.source_sha256,
        littoral=meta.littoral,
        time_sampling=meta.time_sampling,
        source_records=meta.source_records,
        compass_q=fit.best_q,
        calibration=record,
    )
    return CalibratedModel(fit, record, new)
