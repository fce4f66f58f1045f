"""The page's tables of the targets (:mod:`driftloc.evaluation.targets`): the final-error
target, the end-fix target, the calibration of the credible regions, the point estimates of the
posterior and the smoother, in the settings of the report that have the methods."""

from __future__ import annotations

from driftloc.evaluation.config import HEADLINE_TRUTHS
from driftloc.evaluation.report.format import fmt, pct, table
from driftloc.evaluation.results import EvaluationReport
from driftloc.evaluation.stats import coverage_interval, median
from driftloc.evaluation.targets import calibration_target, end_fix_target, final_target


def _verdict(met: bool, failing: tuple[str, ...], unit: str = " steps") -> str:
    return "**met**" if met else f"not met ({', '.join(failing)}{unit})"


def _has(rep: EvaluationReport, *methods: str) -> bool:
    return all(m in rep.config.methods for m in methods)


def final_targets(rep: EvaluationReport) -> str:
    """Per setting and length: HMM / particle filter / dead reckoning median final error (km),
    and whether the HMM is <= the filter and <= half dead reckoning at every length."""
    lengths = rep.configs("length")
    rows = []
    for s in rep.settings():
        chk = final_target(rep, s)
        cells = [
            " / ".join(fmt(chk.values[c][m]) for m in ("hmm", "particle_filter", "dead_reckoning")) for c in lengths
        ]
        rows.append(
            [f"`{s}`" + (" (headline)" if s in HEADLINE_TRUTHS else ""), *cells, _verdict(chk.met, chk.failing)]
        )
    return table(["setting", *[f"{c} steps" for c in lengths], "HMM ≤ PF and ≤ DR / 2"], rows)


def end_targets(rep: EvaluationReport) -> str:
    """Per setting and length: HMM + end fix / straight line / end-corrected dead reckoning
    median per-step error (km), and whether the HMM is below both at every length."""
    if not _has(rep, "hmm_end", "straight_line", "dead_reckoning_end"):
        return "(the report has no end-fix methods)"
    lengths = rep.configs("length")
    rows = []
    for s in rep.settings():
        chk = end_fix_target(rep, s)
        cells = [
            " / ".join(fmt(chk.values[c][m], 2) for m in ("hmm_end", "straight_line", "dead_reckoning_end"))
            for c in lengths
        ]
        rows.append([f"`{s}`", *cells, _verdict(chk.met, chk.failing)])
    return table(["setting", *[f"{c} steps" for c in lengths], "HMM + end < both"], rows)


#: the columns of the coverage table, by method (the verdict names them)
COVERAGE_COLUMNS = {"hmm_mean": "start fix only", "hmm_end_mean": "with the end fix"}


def coverage_cell(rep: EvaluationReport, setting: str, method: str) -> str:
    """``"56 % [48, 63]"``: the pooled coverage of ``method``'s 90 % regions with its 90 %
    bootstrap interval over drifters."""
    lo, hi = coverage_interval(*rep.coverage_runs(setting, method))
    return f"{pct(rep.coverage(setting, method))} [{pct(lo).removesuffix(' %')}, {pct(hi).removesuffix(' %')}]"


def coverage(rep: EvaluationReport) -> str:
    """Share of steps whose true cell lies in the 90 % credible region, per setting, without
    and with the end fix (target 85-95 %), with 90 % bootstrap intervals over drifters."""
    if not _has(rep, "hmm_mean", "hmm_end_mean"):
        return "(the report has no posterior methods)"
    rows = []
    for s in rep.settings():
        chk = calibration_target(rep, s)
        failing = tuple(COVERAGE_COLUMNS[m] for m in chk.failing)
        rows.append(
            [
                f"`{s}`",
                coverage_cell(rep, s, "hmm_mean"),
                coverage_cell(rep, s, "hmm_end_mean"),
                _verdict(chk.met, failing, ""),
            ]
        )
    return table(["setting", "start fix only [90 % interval]", "with the end fix [90 % interval]", "85-95 %"], rows)


POINTS: tuple[str, ...] = ("hmm", "hmm_mean", "hmm_map", "particle_filter", "particle_smoother", "dead_reckoning")


def point_estimates(rep: EvaluationReport) -> str:
    """Pooled median final and per-step error (km) of the Viterbi endpoint, the posterior mean,
    the maximum-posterior cell, the particle filter and its smoother, and dead reckoning."""
    ms = [m for m in POINTS if m in rep.config.methods]
    rows = []
    for s in rep.settings():
        fin = [fmt(median(rep.errors(s, "length", None, m, "final_km"))) for m in ms]
        per = [fmt(median(rep.errors(s, "length", None, m, "mean_km"))) for m in ms]
        rows.append([f"`{s}`", *[f"{a} / {b}" for a, b in zip(fin, per, strict=True)]])
    return table(["setting (final / per-step km)", *[rep.label(m) for m in ms]], rows)


def run_sizes(rep: EvaluationReport) -> str:
    """How big the run behind the page is."""
    cfg = rep.config
    rows = [
        ["drifters per log length (experiment 1)", str(cfg.runs)],
        ["log lengths", ", ".join(str(s) for s in cfg.steps)],
        ["drifters per region / start experiment", f"{cfg.region_runs} / {cfg.start_runs}"],
        ["particles (filter) / kept for the smoother", f"{cfg.particles} / {cfg.smoother_particles}"],
        ["settings", ", ".join(f"`{s}`" for s in cfg.truth)],
        ["wall time of this model's evaluation", f"{rep.elapsed_s / 60:.0f} min"],
    ]
    return table(["run size", "value"], rows)
