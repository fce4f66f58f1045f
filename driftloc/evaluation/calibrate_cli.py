"""``driftloc calibrate``: fit the HMM's ``r`` and compass accuracy ``q`` to a fleet's logs with
surfacing fixes and write them into a new version of the model. The fit is the core's
(:func:`driftloc.calibration.calibrate_model`); this module parses the command and prints the
likelihood grid with the report's tables."""

from __future__ import annotations

import argparse
import glob
import json
from typing import Any

from driftloc.calibration import HOLDOUT, Q_GRID, R_GRID, LogFit, calibrate_model
from driftloc.evaluation.report.format import grid_table


def float_list(text: str) -> tuple[float, ...]:
    """Comma-separated numbers in [0, 1] (``"0.4,0.8"``), an argparse type."""
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if not vals or min(vals) < 0 or max(vals) > 1:
        raise argparse.ArgumentTypeError(f"expected probabilities in [0, 1], got {text!r}")
    return vals


def fit_markdown(fit: LogFit) -> str:
    """The likelihood grid of ``fit`` as a markdown table (rows r, columns q; best in bold)."""
    return grid_table(fit.log_likelihood, fit.r_values, fit.q_values, (fit.best_r, fit.best_q), "log-likelihood")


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
    print(fit_markdown(fit))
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
