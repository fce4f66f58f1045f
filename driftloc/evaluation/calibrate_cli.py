"""``driftloc calibrate``: fit the HMM's ``r`` and compass accuracy ``q`` to a fleet's logs with
surfacing fixes (maximum likelihood, :func:`~driftloc.evaluation.calibrate.calibrate_logs`) and
write them into a new version of the model."""

from __future__ import annotations

import argparse
import glob
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from driftloc.evaluation.calibrate import LogFit, calibrate_logs

if TYPE_CHECKING:  # pragma: no cover
    from driftloc.log import CompassLog
    from driftloc.model import Model


#: the default grids of ``r`` and ``q`` and the share of logs held back (``driftloc calibrate``
#: and the service's calibration job)
R_GRID: tuple[float, ...] = (0.4, 0.6, 0.8, 0.95)
Q_GRID: tuple[float, ...] = (0.5, 0.6, 0.7, 0.8, 0.9)
HOLDOUT = 0.25


def float_list(text: str) -> tuple[float, ...]:
    """Comma-separated numbers in [0, 1] (``"0.4,0.8"``), an argparse type."""
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if not vals or min(vals) < 0 or max(vals) > 1:
        raise argparse.ArgumentTypeError(f"expected probabilities in [0, 1], got {text!r}")
    return vals


def summary(fit: LogFit) -> dict[str, Any]:
    """JSON-ready record of a fit (the new model's ``calibration`` metadata)."""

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
    :func:`~driftloc.evaluation.calibrate.calibrate_logs`, the chain rebuilt from ``roms`` (the
    ROMS file(s) the model was built from) with the model's own build options, and make the new
    model version carrying the fitted ``r``, ``q`` and the record of the fit.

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
    record = summary(fit)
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


def cmd_calibrate(args: argparse.Namespace) -> int:
    from driftloc.log import load_log
    from driftloc.model import load_model, save_model

    model = load_model(args.model)
    paths = sorted({p for pattern in args.logs for p in (glob.glob(pattern) or [pattern])})
    logs = [load_log(p) for p in paths]
    done = calibrate_model(  # a DriftlocError is reported by driftloc's main
        model,
        args.roms,
        logs,
        r_values=args.r,
        q_values=args.q,
        holdout=args.holdout,
        seed=args.seed,
        base_q=args.base_q,
    )
    fit, record = done.fit, done.record
    saved = save_model(done.model, args.out)
    print(fit.to_markdown())
    print(f"fitted on {len(fit.fitted)} logs: r {fit.base_r:g} -> {fit.best_r:g}, q {fit.base_q:g} -> {fit.best_q:g}")
    if fit.held_back:
        print(
            f"held back {len(fit.held_back)} logs: log-likelihood per log {fit.held_loglik_before:.2f} -> "
            f"{fit.held_loglik_after:.2f}; median miss of the end fix without it "
            f"{fit.held_final_km_before:.2f} -> {fit.held_final_km_after:.2f} km"
        )
    print(f"model written to {saved.path} (checksum {saved.checksum[:12] if saved.checksum else '?'})")
    if args.json:
        print(json.dumps(record, indent=2))
    return 0


def add_cli(sub: Any) -> argparse.ArgumentParser:
    """Register ``driftloc calibrate``."""
    p = sub.add_parser(
        "calibrate",
        help="fit r and the compass accuracy q to logs with surfacing fixes; write a new model version",
        description="Maximum likelihood of r (the chain is rebuilt from the ROMS source per r) and q over "
        "the logs' readings and end fixes; a share of the logs is held back to report the gain.",
    )
    p.add_argument("--model", required=True, help="the model to calibrate (driftloc build)")
    p.add_argument("--roms", required=True, help="the ROMS file(s) the model was built from")
    p.add_argument("--logs", required=True, nargs="+", help="compass logs with end fixes (files or globs)")
    p.add_argument("--out", required=True, help="directory of the new model version")
    p.add_argument("--r", type=float_list, default=R_GRID, help="r grid (default 0.4,0.6,0.8,0.95)")
    p.add_argument("--q", type=float_list, default=Q_GRID, help="q grid (default 0.5,...,0.9)")
    p.add_argument("--holdout", type=float, default=HOLDOUT, help="share of logs held back (default 0.25)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fit / held-back split (default 0)")
    p.add_argument("--base-q", type=float, default=None, help="the q the model was used with (default: its own or 0.8)")
    p.add_argument("--json", action="store_true", help="also print the fit as JSON")
    p.set_defaults(func=cmd_calibrate)
    return p
