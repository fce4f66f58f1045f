"""The forecast-error members on the evaluation: coverage of the 90 % regions and errors of the
HMM with K members (:mod:`driftloc.members`) beside the single chain, the particle filter and
dead reckoning, on the same drifters (one ``run_evaluation`` with every variant as a plugin).

    python docs/members_study.py --runs 4 --steps 20,60 --variants 33:0.1:35 33:0.1:35:0.05

A variant is ``K:AMPLITUDE:LENGTH_KM[:SWITCH]`` (K members counting the model's own chain; SWITCH
the probability per step that the member is drawn afresh, none: persistent). Prints one
markdown table per setting: pooled coverage of the 90 % regions [90 % interval], median final
and per-step error (km), start fix only and with the end fix.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from driftloc.evaluation import run_evaluation
from driftloc.evaluation.config import EvaluationConfig
from driftloc.evaluation.methods.members import MemberSpec, member_methods
from driftloc.evaluation.stats import bootstrap_interval, coverage_interval

BASE = ("hmm", "hmm_end", "hmm_mean", "hmm_end_mean", "dead_reckoning", "dead_reckoning_end", "particle_filter")


def parse_variant(text: str) -> MemberSpec:
    parts = text.split(":")
    if len(parts) not in (3, 4):
        raise argparse.ArgumentTypeError(f"variant {text!r}: K:AMPLITUDE:LENGTH_KM[:SWITCH]")
    k, amp, length = int(parts[0]), float(parts[1]), float(parts[2])
    return MemberSpec(k, amp, length, switch=float(parts[3]) if len(parts) == 4 else None)


def prefix(spec: MemberSpec) -> str:
    sw = "" if spec.switch is None else f"_s{spec.switch:g}"
    return f"m{spec.k}_a{spec.amplitude:g}_l{spec.length_km:g}{sw}".replace(".", "p")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--steps", default="20,60")
    ap.add_argument("--truth", default="rk4-perturbed,heading,heading-mismatch,rk4-layer")
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", nargs="+", type=parse_variant, default=[parse_variant("33:0.1:35")])
    ap.add_argument("--model", default=None, help="saved model directory (default: build the sample's)")
    ap.add_argument("--csv", default=None, help="also write the runs' CSV here")
    args = ap.parse_args(argv)

    from driftloc.build import build_model
    from driftloc.model import load_model
    from driftloc.roms import read_layer
    from driftloc.sample import sample_path

    if args.model is None:
        out = Path("/tmp/driftloc-members-study/model")
        model = build_model(sample_path(), out=out) if not (out / "model.json").exists() else load_model(out)
    else:
        model = load_model(args.model)
    truths = tuple(t.strip() for t in args.truth.split(","))
    plugins = []
    names: list[str] = []
    for spec in args.variants:
        p = prefix(spec)
        plugins += list(member_methods(spec, prefix=p))
        names += [p, f"{p}_mean", f"{p}_end", f"{p}_end_mean"]
    cfg = EvaluationConfig(
        runs=args.runs,
        steps=tuple(int(s) for s in args.steps.split(",")),
        truth=truths,
        experiments=("length",),
        truth_record=3,
        particles=args.particles,
        smoother_particles=100,
        seed=args.seed,
        methods=BASE + tuple(names),
    )
    t0 = time.perf_counter()
    rep = run_evaluation(
        model, config=cfg, plugins=plugins, truth_layer=read_layer(sample_path()), progress=False, examples=False
    )
    print(f"{args.runs} drifters per length {cfg.steps}, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if args.csv:
        Path(args.csv).write_text(rep.to_csv())
    print(f"\nrun: {args.runs} drifters per length at {', '.join(map(str, cfg.steps))} steps, seed {args.seed}\n")
    for s in truths:
        print(f"\n**{s}**\n")
        print(
            "| method | coverage, start fix [90 %] | coverage, end fix [90 %] | final km | per-step km | + end fix per-step km |"
        )
        print("|---|---|---|---|---|---|")
        rows = [("hmm", "hmm_mean", "hmm_end_mean", "single chain")]
        rows += [(prefix(v), f"{prefix(v)}_mean", f"{prefix(v)}_end_mean", prefix(v)) for v in args.variants]
        for vit, mean, end_mean, label in rows:
            cells = [label]
            for m in (mean, end_mean):
                lo, hi = coverage_interval(*rep.coverage_runs(s, m))
                cells.append(f"{100 * rep.coverage(s, m):.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]")
            fin = np.median(rep.errors(s, "length", None, vit, "final_km"))
            fin_mean = np.median(rep.errors(s, "length", None, mean, "final_km"))
            per = np.median(rep.errors(s, "length", None, mean, "mean_km"))
            per_end = np.median(rep.errors(s, "length", None, end_mean, "mean_km"))
            cells += [f"{fin:.1f} (Viterbi) / {fin_mean:.1f} (mean)", f"{per:.1f}", f"{per_end:.1f}"]
            print("| " + " | ".join(cells) + " |")
        for m, lab in (("particle_filter", "particle filter"), ("dead_reckoning", "dead reckoning")):
            fin = np.median(rep.errors(s, "length", None, m, "final_km"))
            per = np.median(rep.errors(s, "length", None, m, "mean_km"))
            end = "dead_reckoning_end" if m == "dead_reckoning" else None
            per_end = f"{np.median(rep.errors(s, 'length', None, end, 'mean_km')):.1f}" if end else "-"
            print(f"| {lab} | - | - | {fin:.1f} | {per:.1f} | {per_end} |")
        print(
            "\npaired final error of the posterior mean minus the baseline's, median [90 % bootstrap interval], km:\n"
        )
        pf = rep.errors(s, "length", None, "particle_filter", "final_km")
        dr = rep.errors(s, "length", None, "dead_reckoning", "final_km")
        for mean, label in [("hmm_mean", "single chain")] + [(f"{prefix(v)}_mean", prefix(v)) for v in args.variants]:
            a = rep.errors(s, "length", None, mean, "final_km")
            parts = []
            for b, name in ((pf, "particle filter"), (dr / 2, "half of dead reckoning")):
                d = a - b
                lo, hi = bootstrap_interval(d)
                parts.append(f"{name} {np.median(d):+.1f} [{lo:+.1f}, {hi:+.1f}]")
            print(f"* {label}: " + "; ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
