"""Table cells that ``summary.md`` (:mod:`.summary`) and the docs page's tables (:mod:`.page`)
both show, formatted once."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from driftloc.evaluation.report.format import fmt
from driftloc.evaluation.results import EvaluationReport
from driftloc.evaluation.stats import bootstrap_interval, median


def final_summed(rep: EvaluationReport, setting: str, experiment: str, config: str, method: str) -> str:
    """``"final / summed"``: the median final error (km, one decimal) and the median summed
    error (km, whole) of ``method``'s drifters of one configuration."""
    final = median(rep.errors(setting, experiment, config, method, "final_km"))
    summed = median(rep.errors(setting, experiment, config, method, "summed_km"))
    return f"{fmt(final)} / {fmt(summed, 0)}"


def paired_median(d: NDArray[np.float64]) -> str:
    """``"median [lo, hi]"``: the median of paired differences ``(n,)`` (km) with its 90 %
    bootstrap interval."""
    lo, hi = bootstrap_interval(d)
    return f"{fmt(median(d))} [{fmt(lo)}, {fmt(hi)}]"
