"""The tables of ``docs/evaluation.md``, each from the reports it summarises (the page is
filled by ``python docs/evaluation_page.py``; the series' tables are :mod:`.series`, the
targets' :mod:`.honest`).

``default`` is the report of the default (RK4 flow-map) model, ``euler`` the same evaluation of
the paper's Euler-step chain on the same drifters. Every function returns one markdown table;
:data:`TABLES` names them as the page's blocks do.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from driftloc.evaluation.config import describe
from driftloc.evaluation.report import honest, series
from driftloc.evaluation.report.cells import final_summed, paired_median
from driftloc.evaluation.report.format import fmt, pct, table
from driftloc.evaluation.report.selection import (
    START_VARIANTS,
    all_methods,
    baselines,
    end_fix_baselines,
    final_competitors,
    present,
)
from driftloc.evaluation.results import EvaluationReport
from driftloc.evaluation.stats import Comparison, median, win_rate

#: the three methods of the headline cells "HMM / dead reckoning / particle filter"
HEADLINE: tuple[str, ...] = ("hmm", "dead_reckoning", "particle_filter")
_INTEGRATORS = {"rk4": "RK4", "euler": "Euler"}


@dataclass(frozen=True, eq=False)
class PageInputs:
    """What the page is made from: the two reports of the sample, the two calibration grid
    tables and the reports of the tidal series' models (:mod:`~driftloc.evaluation.report.series`:
    model label -> report)."""

    default: EvaluationReport
    euler: EvaluationReport
    calibration_default: str
    calibration_euler: str
    series: Mapping[str, EvaluationReport] = field(default_factory=dict)
    #: the prediction tables by block name (:func:`driftloc.evaluation.prediction.page_tables`)
    prediction: Mapping[str, str] = field(default_factory=dict)


def _lengths(rep: EvaluationReport) -> list[str]:
    return rep.configs("length")


def _integrator(rep: EvaluationReport) -> str:
    name = str(rep.model_info.get("integrator", "euler"))
    return _INTEGRATORS.get(name, name)


def _final(
    rep: EvaluationReport, s: str, method: str, config: str | None = None, metric: str = "final_km"
) -> NDArray[np.float64]:
    """Experiment 1's ``(runs,)`` errors (km) of a method, one length or pooled."""
    return rep.errors(s, "length", config, method, metric)


def experiments(rep: EvaluationReport) -> str:
    """What the three experiments vary and how many drifters each has."""
    cfg = rep.config
    rows = []
    if "length" in cfg.experiments:
        steps = ", ".join(str(s) for s in cfg.steps)
        rows.append(
            [
                "1. error vs log length",
                f"{steps} compass readings",
                f"{cfg.runs} per length, start cell uniform over the water",
            ]
        )
    if "region" in cfg.experiments:
        rows.append(
            [
                "2. error by start region",
                f"every attractor `B_i` and transient group `B(j)`, `B(i,j)` with ≥ {cfg.min_region_cells} cells",
                f"{cfg.region_runs} per region, {cfg.region_steps} readings",
            ]
        )
    if "start" in cfg.experiments:
        rows.append(
            [
                "3. deterministic vs neighbourhood start",
                describe("π on the start cell vs uniform over its {ring} ring", cfg),
                f"{cfg.start_runs} drifters, {cfg.start_steps} readings",
            ]
        )
    return table(["experiment", "what varies", "drifters"], rows)


def settings(rep: EvaluationReport) -> str:
    """How each setting makes the true ocean and what it tests."""
    details = rep.model_info.get("truth_details", {})
    rows = []
    for s in rep.settings():
        spec = rep.setting_specs[s]
        about = describe(spec.about or spec.description, rep.config)
        if details.get(s):
            about += f" ({details[s]})"
        rows.append([f"`{s}`", about, spec.tests])
    return table(["setting", 'the "true ocean"', "what it tests"], rows)


def methods(rep: EvaluationReport) -> str:
    """What each method uses and how it works."""
    rows = []
    for m in all_methods(rep):
        spec = rep.method_specs[m]
        label = f"**{spec.label}**" if m == "hmm" else spec.label
        rows.append([label, spec.uses, spec.describe(rep.config)])
    return table(["method", "uses", "how"], rows)


def truths(default: EvaluationReport, euler: EvaluationReport) -> str:
    """What the truths look like, with the share of true moves off each model's chain."""
    rows = []
    for s in default.settings():
        d, e = default.truth_facts(s), euler.truth_facts(s)
        if d is None:
            continue
        rows.append(
            [
                f"`{s}`",
                f"{fmt(d.median_travel_km)} km",
                pct(d.off_support),
                pct(e.off_support) if e is not None else "–",
                pct(d.at_wall),
            ]
        )
    header = [
        "setting",
        "median displacement start → end",
        f"true moves off the chain, default ({_integrator(default)})",
        f"same, {_integrator(euler)} chain",
        "end on a wall / grid edge",
    ]
    return table(header, rows)


def _medians(rep: EvaluationReport, s: str, config: str | None, mask: NDArray[np.bool_] | None = None) -> str:
    """``"hmm / dead reckoning / particle filter"`` median final errors (of the masked drifters)."""
    cells = []
    for m in present(rep, HEADLINE):
        v = _final(rep, s, m, config)
        cells.append(fmt(median(v if mask is None else v[mask])))
    return " / ".join(cells)


def headline(rep: EvaluationReport) -> str:
    """Median final error of the HMM, dead reckoning and the particle filter by log length and
    pooled, and whether the HMM's median is below dead reckoning's at every length."""
    lengths = _lengths(rep)
    rows = []
    for s in rep.settings():
        worse = [
            c for c in lengths if not median(_final(rep, s, "hmm", c)) < median(_final(rep, s, "dead_reckoning", c))
        ]
        verdict = "**yes**" if not worse else f"no ({', '.join(worse)} steps)"
        rows.append([f"`{s}`", *[_medians(rep, s, c) for c in lengths], _medians(rep, s, None), verdict])
    pooled = len(_final(rep, rep.settings()[0], "hmm")) if rows else 0
    header = ["setting", *[f"{c} steps" for c in lengths], f"pooled ({pooled})", "HMM < DR at every length"]
    return table(header, rows)


def _paired(a: NDArray[np.float64], b: NDArray[np.float64]) -> str:
    """``median(a - b) [90 % interval] win rate of a``."""
    return f"{paired_median(a - b)} {pct(win_rate(a, b))}"


def paired(rep: EvaluationReport, baseline: str, pooled: bool = False) -> str:
    """Paired median of (HMM − ``baseline``) final error with its 90 % bootstrap interval and
    the HMM's win rate, by log length (and pooled)."""
    lengths = _lengths(rep)
    configs: list[str | None] = [*lengths, None] if pooled else list(lengths)
    rows = [
        [f"`{s}`", *[_paired(_final(rep, s, "hmm", c), _final(rep, s, baseline, c)) for c in configs]]
        for s in rep.settings()
    ]
    header = ["setting", *[f"{c} steps" for c in lengths], *(["pooled"] if pooled else [])]
    return table(header, rows)


def pooled(rep: EvaluationReport) -> str:
    """Pooled medians (experiment 1) of every method's final and summed error, and the mean
    error of the end-fix methods."""
    final = ["hmm", *baselines(rep)]
    ends = ["hmm_end", *end_fix_baselines(rep)] if end_fix_baselines(rep) else []
    header = (
        ["setting"]
        + [f"{rep.label(m)} final" for m in final]
        + [f"{rep.label(m)} summed" for m in final]
        + [f"{rep.label(m)} mean" for m in ends]
    )
    rows = []
    for s in rep.settings():
        rows.append(
            [f"`{s}`"]
            + [fmt(median(_final(rep, s, m))) for m in final]
            + [fmt(median(_final(rep, s, m, metric="summed_km")), 0) for m in final]
            + [fmt(median(_final(rep, s, m, metric="mean_km"))) for m in ends]
        )
    return table(header, rows)


def reduction(rep: EvaluationReport) -> str:
    """``1 − median(HMM) / median(baseline)`` with the HMM's win rate, pooled, per baseline and
    setting."""
    settings_ = rep.settings()

    def cell(cmp: Comparison) -> str:
        return f"{pct(cmp.reduction)} ({pct(cmp.win_rate)})"

    rows = []
    for b in baselines(rep):
        for metric in ("final_km", "summed_km"):
            name = f"{rep.label(b)} ({metric.removesuffix('_km')})"
            rows.append([name, *[cell(rep.comparison(s, b, metric=metric)) for s in settings_]])
    for b in end_fix_baselines(rep):
        name = f"{rep.label(b)}, mean ({rep.label('hmm_end')})"
        rows.append([name, *[cell(rep.comparison(s, b, metric="mean_km", method="hmm_end")) for s in settings_]])
    return table(["baseline (error)", *[f"`{s}`" for s in settings_]], rows)


def same_drifters(a: EvaluationReport, b: EvaluationReport, setting: str) -> bool:
    """Whether two reports' drifters of a setting (experiment 1) are the same: equal start and
    end cells and displacements, run by run."""

    def key(rep: EvaluationReport) -> list[tuple[str, int, int, int, float]]:
        return [(r.config, r.run, r.start_cell, r.end_cell, r.travel_km) for r in rep.drifters(setting)]

    ka = key(a)
    return bool(ka) and ka == key(b)


def _reduction(rep: EvaluationReport, setting: str, baseline: str) -> str:
    return pct(rep.comparison(setting, baseline).reduction)


def versus(default: EvaluationReport, euler: EvaluationReport) -> str:
    """The two models side by side on the settings whose drifters are the same in both."""
    new, old = _integrator(default), _integrator(euler)
    arrow = f"{old} → {new}"
    rows = []
    for s in default.settings():
        if not same_drifters(default, euler, s):
            continue
        a, b = _final(default, s, "hmm"), _final(euler, s, "hmm")
        off_d, off_e = default.truth_facts(s), euler.truth_facts(s)
        end_d = median(_final(default, s, "hmm_end", metric="mean_km"))
        end_e = median(_final(euler, s, "hmm_end", metric="mean_km"))
        rows.append(
            [
                f"`{s}`",
                f"{pct(off_e.off_support)} → {pct(off_d.off_support)}",
                f"{fmt(median(b))} → {fmt(median(a))}",
                paired_median(a - b),
                f"{pct(float(np.mean(a < b)))} / {pct(float(np.mean(a > b)))}",
                f"{fmt(end_e)} → {fmt(end_d)}",
                f"{_reduction(euler, s, 'dead_reckoning')} → {_reduction(default, s, 'dead_reckoning')}",
                f"{_reduction(euler, s, 'particle_filter')} → {_reduction(default, s, 'particle_filter')}",
            ]
        )
    header = [
        "setting",
        f"moves off the chain, {arrow}",
        f"HMM final (pooled median), {arrow}",
        f"paired {new} − {old}, km [90 %]",
        f"{new} closer / further",
        f"HMM + end fix mean, {arrow}",
        f"HMM vs DR final reduction, {arrow}",
        f"HMM vs PF final reduction, {arrow}",
    ]
    return table(header, rows)


def regions(rep: EvaluationReport) -> str:
    """Median final / summed error by start region (experiment 2), one row per setting."""
    g = rep.model_info["groups"]
    sizes = {a["label"]: a["cells"] for a in g["attractors"]} | {t["label"]: t["cells"] for t in g["transient_groups"]}
    methods_ = final_competitors(rep)
    rows = []
    for region in rep.configs("region"):
        for i, s in enumerate(rep.settings()):
            cells = [final_summed(rep, s, "region", region, m) for m in methods_]
            rows.append([f"{region} ({sizes.get(region, '?')} cells)" if i == 0 else "", f"`{s}`", *cells])
    return table(["region", "setting", *[rep.label(m) for m in methods_]], rows)


_START_NAMES = {
    "hmm": "deterministic",
    "hmm_neighbourhood": "neighbourhood ({ring} ring)",
    "hmm_uniform": "uniform over the water",
}


def starts(rep: EvaluationReport) -> str:
    """Final error (median [p25, p75]) and median summed error of the start variants
    (experiment 3)."""
    variants = present(rep, START_VARIANTS)
    rows = []
    for s in rep.settings():
        cells = []
        for m in variants:
            v = rep.errors(s, "start", "start", m, "final_km")
            p25, p75 = np.percentile(v, [25, 75]) if v.size else (float("nan"), float("nan"))
            summed = median(rep.errors(s, "start", "start", m, "summed_km"))
            cells.append(f"{fmt(median(v))} [{fmt(float(p25))}, {fmt(float(p75))}], {fmt(summed, 0)}")
        rows.append([f"`{s}`", *cells])
    return table(["setting", *[describe(_START_NAMES[m], rep.config) for m in variants]], rows)


def boundary(rep: EvaluationReport) -> str:
    """Experiment 1 split by where the truth ends: inside, or on a wall or the grid edge."""
    rows = []
    for s in rep.settings():
        wall = rep.ends_on_wall(s)
        rows.append(
            [
                f"`{s}`",
                str(int(np.count_nonzero(~wall))),
                _medians(rep, s, None, ~wall),
                str(int(np.count_nonzero(wall))),
                _medians(rep, s, None, wall),
            ]
        )
    trio = " / ".join(("HMM", "DR", "PF")[: len(present(rep, HEADLINE))])
    header = ["setting", "ends inside: drifters", trio, "ends on a wall or edge: drifters", trio]
    return table(header, rows)


#: the page's tables by block name
TABLES: dict[str, Callable[[PageInputs], str]] = {
    "run-sizes": lambda p: honest.run_sizes(p.default),
    "targets-final": lambda p: honest.final_targets(p.default),
    "targets-end": lambda p: honest.end_targets(p.default),
    "coverage": lambda p: honest.coverage(p.default),
    "point-estimates": lambda p: honest.point_estimates(p.default),
    "experiments": lambda p: experiments(p.default),
    "settings": lambda p: settings(p.default),
    "methods": lambda p: methods(p.default),
    "truths": lambda p: truths(p.default, p.euler),
    "headline": lambda p: headline(p.default),
    "paired-dead-reckoning": lambda p: paired(p.default, "dead_reckoning"),
    "paired-particle-filter": lambda p: paired(p.default, "particle_filter", pooled=True),
    "pooled": lambda p: pooled(p.default),
    "reduction": lambda p: reduction(p.default),
    "euler-headline": lambda p: headline(p.euler),
    "euler-versus-default": lambda p: versus(p.default, p.euler),
    "calibration-euler": lambda p: p.calibration_euler,
    "calibration-default": lambda p: p.calibration_default,
    "regions": lambda p: regions(p.default),
    "starts": lambda p: starts(p.default),
    "boundary": lambda p: boundary(p.default),
    "forecast-time": lambda p: series.forecast_time(p.series),
    "later-day": lambda p: series.later_day(p.series),
    "later-day-end": lambda p: series.later_day_end(p.series),
    "prediction": lambda p: p.prediction["prediction"],
    "prediction-series": lambda p: p.prediction["prediction-series"],
}
