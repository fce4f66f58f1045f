"""The page's tables of the forecast series (``rk4-forecast`` and ``later-day``): the sample's
three hours cannot serve 12 h steps, so these run on the synthetic tidal series made from it
(:func:`driftloc.sample.tidal_series`), with three models of that series on the same drifters.

``reports`` maps a model label (:data:`SERIES_MODELS`) to its evaluation: the time-varying model
of the whole series runs ``rk4-forecast`` only (the evaluation's methods start at the model's
first step, so a log on a later day would meet the first day's matrices); the two frozen models
of the first day (its first record, its 25 h mean) run both settings.
"""

from __future__ import annotations

from collections.abc import Mapping

from driftloc.evaluation.report.format import fmt, table
from driftloc.evaluation.report.honest import coverage_cell
from driftloc.evaluation.results import EvaluationReport
from driftloc.evaluation.stats import median
from driftloc.evaluation.targets import end_fix_target, final_target

#: the series models of the page: label -> ``driftloc build`` options
SERIES_MODELS: dict[str, dict[str, object]] = {
    "time-varying": {"time_varying": True},
    "frozen first record": {},
    "25 h mean of the first day": {"time_mean_hours": 25.0},
}
#: the later day's settings run on the frozen models only
LATER_MODELS: tuple[str, ...] = ("frozen first record", "25 h mean of the first day")
FORECAST_METHODS: tuple[str, ...] = ("hmm", "hmm_mean", "dead_reckoning", "particle_filter")


def _with(reports: Mapping[str, EvaluationReport], setting: str) -> list[tuple[str, EvaluationReport]]:
    return [(label, rep) for label, rep in reports.items() if setting in rep.settings()]


def _lengths(pairs: list[tuple[str, EvaluationReport]]) -> list[str]:
    return pairs[0][1].configs("length") if pairs else []


def forecast_time(reports: Mapping[str, EvaluationReport]) -> str:
    """``rk4-forecast`` (the truth through the series' records from the model's start): median
    final error of the HMM, its posterior mean, dead reckoning and the particle filter by log
    length, and the coverage of the 90 % regions, one row per model."""
    pairs = _with(reports, "rk4-forecast")
    if not pairs:
        return "(no series report has rk4-forecast)"
    lengths = _lengths(pairs)
    rows = []
    for label, rep in pairs:
        cells = [
            " / ".join(fmt(median(rep.errors("rk4-forecast", "length", c, m, "final_km"))) for m in FORECAST_METHODS)
            for c in lengths
        ]
        rows.append([label, *cells, coverage_cell(rep, "rk4-forecast", "hmm_mean")])
    header = ["model of the series", *[f"{c} steps" for c in lengths], "90 % region coverage [90 % interval]"]
    return table(header, rows)


def later_day(reports: Mapping[str, EvaluationReport]) -> str:
    """``later-day`` (the truth a day after the model's time): the three targets per frozen
    model: HMM / particle filter / dead reckoning median final error by length and whether the
    final target holds, the end-fix target, and the coverage of the 90 % regions."""
    pairs = _with(reports, "later-day")
    if not pairs:
        return "(no series report has later-day)"
    lengths = _lengths(pairs)
    rows = []
    for label, rep in pairs:
        fin = final_target(rep, "later-day")
        end = end_fix_target(rep, "later-day")
        cells = [
            " / ".join(fmt(fin.values[c][m]) for m in ("hmm", "particle_filter", "dead_reckoning")) for c in lengths
        ]
        rows.append(
            [
                label,
                *cells,
                "**met**" if fin.met else f"not met ({', '.join(fin.failing)} steps)",
                "**met**" if end.met else f"not met ({', '.join(end.failing)} steps)",
                coverage_cell(rep, "later-day", "hmm_mean"),
            ]
        )
    header = [
        "model (from the first day)",
        *[f"{c} steps" for c in lengths],
        "final: HMM ≤ PF and ≤ DR / 2",
        "end fix: HMM + end < both",
        "90 % coverage [interval]",
    ]
    return table(header, rows)


def later_day_end(reports: Mapping[str, EvaluationReport]) -> str:
    """``later-day`` with the end fix: HMM + end fix / straight line / end-corrected dead
    reckoning median per-step error (km) by length, one row per frozen model."""
    pairs = _with(reports, "later-day")
    if not pairs:
        return "(no series report has later-day)"
    lengths = _lengths(pairs)
    rows = []
    for label, rep in pairs:
        end = end_fix_target(rep, "later-day")
        cells = [
            " / ".join(fmt(end.values[c][m], 2) for m in ("hmm_end", "straight_line", "dead_reckoning_end"))
            for c in lengths
        ]
        rows.append([label, *cells])
    return table(["model (from the first day)", *[f"{c} steps" for c in lengths]], rows)
