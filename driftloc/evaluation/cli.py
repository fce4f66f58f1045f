"""``driftloc evaluate``: the command line of the evaluation (flags, and what it prints)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from driftloc.evaluation.config import DEFAULT_TRUTHS, EvaluationConfig
from driftloc.evaluation.report import write_report
from driftloc.evaluation.runner import run_evaluation
from driftloc.evaluation.truth import SETTINGS

DESCRIPTION = "Evaluation: the paper's three experiments, with baselines, in two kinds of setting."


def int_list(text: str) -> tuple[int, ...]:
    """Comma-separated positive integers (``"20,40"``), an argparse type."""
    try:
        vals = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from exc
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return vals


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``driftloc evaluate`` on an argparse subparsers object; returns its parser."""
    p = subparsers.add_parser(
        "evaluate",
        help="reproduce the paper's experiments with baselines; write CSV, markdown and plots",
        description=DESCRIPTION,
    )
    p.add_argument("--model", required=True, help="model directory (driftloc build)")
    p.add_argument("--runs", type=int, default=50, help="drifters per log length (default 50)")
    p.add_argument(
        "--steps",
        type=int_list,
        default=(20, 40, 60, 80, 100),
        help="comma-separated log lengths (default 20,40,60,80,100)",
    )
    p.add_argument("--report", required=True, help="output directory of the report")
    p.add_argument("--seed", type=int, default=0, help="base random seed (default 0)")
    p.add_argument(
        "--truth",
        default=",".join(DEFAULT_TRUTHS),
        help="comma-separated truth settings: " + ", ".join(SETTINGS) + f" (default {','.join(DEFAULT_TRUTHS)})",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a small smoke-test evaluation (5 runs, lengths 10,20, 200 particles)",
    )
    p.add_argument(
        "--truth-roms",
        default=None,
        help="ROMS file (or quoted glob of a series) on the model grid for the rk4-layer, rk4-forecast and "
        "later-day settings",
    )
    p.add_argument(
        "--truth-record",
        type=int,
        default=0,
        help="record of --truth-roms used as the true field (default 0)",
    )
    p.add_argument(
        "--truth-offset-hours",
        type=float,
        default=None,
        help="later-day: hours after the model's time at which the drifts start (default 24)",
    )
    p.add_argument(
        "--depth",
        type=float,
        default=None,
        help="depth in m of the --truth-roms layer (default: the model's)",
    )
    p.add_argument("--particles", type=int, default=None, help="particle-filter particles")
    p.add_argument("--q", type=float, default=None, help="HMM compass accuracy q (default 0.8)")
    p.add_argument(
        "--perturbation",
        type=float,
        default=None,
        help="RMS speed of the rk4-perturbed perturbation, m/s (default 0.1)",
    )
    p.add_argument(
        "--experiments",
        default=None,
        help="comma-separated experiments to run: length, region, start (default all; the region and start "
        "experiments draw 40 and 50 readings)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cli_evaluate)
    return p


def _cli_evaluate(args: argparse.Namespace) -> int:
    from driftloc.errors import DriftlocError
    from driftloc.model import load_model

    try:
        mdl = load_model(args.model)
        truth = tuple(t.strip() for t in str(args.truth).split(",") if t.strip())
        layer = None
        if args.truth_roms:
            from driftloc.readers import read_layer  # any reader's files, picked from the content

            depth = mdl.meta.depth if args.depth is None else args.depth
            from driftloc.roms import expand_sources

            files = expand_sources([args.truth_roms])
            layer = read_layer(files[0] if len(files) == 1 else files, depth=depth)
            if not {"rk4-layer", "rk4-forecast", "later-day"} & set(truth):
                truth = (*truth, "rk4-layer")
        opts: dict[str, Any] = {
            "truth": truth,
            "seed": args.seed,
            "truth_record": args.truth_record,
        }
        for name in ("particles", "q", "perturbation"):
            if getattr(args, name) is not None:
                opts[name] = getattr(args, name)
        if args.truth_offset_hours is not None:
            opts["truth_offset_h"] = args.truth_offset_hours
        if args.experiments:
            opts["experiments"] = tuple(e.strip() for e in args.experiments.split(",") if e.strip())
        if args.quick:
            cfg = EvaluationConfig.quick(**opts)
        else:
            cfg = EvaluationConfig(runs=args.runs, steps=tuple(args.steps), **opts)
        rep = run_evaluation(mdl, config=cfg, truth_layer=layer, progress=not args.no_progress)
        files = write_report(rep, args.report)
    except (DriftlocError, ValueError, OSError) as exc:
        print(f"driftloc evaluate: error: {exc}", file=sys.stderr)
        return 2
    for s in rep.settings():
        verdict = "below" if rep.hmm_beats_dead_reckoning(s) else "NOT below"
        print(f"{s}: HMM median final error {verdict} dead reckoning's at every log length")
    print(f"report: {files['markdown']} ({len(rep.records)} rows in {files['csv'].name}, {rep.elapsed_s:.0f} s)")
    return 0
