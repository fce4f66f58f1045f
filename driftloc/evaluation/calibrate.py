"""Calibration of the HMM's ``r`` and ``q`` on simulated drifters of held-out seeds: a grid
search that rebuilds the chain for every ``r`` and runs experiment ``length`` for every ``q``,
scored by the median final error (the calibration tables of docs/evaluation.md).

The fit to a fleet's real logs (maximum likelihood, ``driftloc calibrate``) is model fitting,
not evaluation: :mod:`driftloc.calibration`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from driftloc.calibration.fit import chains_by_r
from driftloc.evaluation.config import EvaluationConfig
from driftloc.evaluation.report.format import grid_table
from driftloc.evaluation.results import EvaluationReport
from driftloc.evaluation.runner import run_evaluation
from driftloc.evaluation.stats import median
from driftloc.layer import Layer


@dataclass(frozen=True)
class CalibrationResult:
    """Grid search over the chain's ``r`` and the emission's ``q``.

    Attributes:
        r_values, q_values: the grid.
        score: ``(len(r_values), len(q_values))`` float64: median over log lengths of the HMM's
            median final-location error (km) on the calibration drifters.
        dead_reckoning: the same score for dead reckoning (does not depend on r or q).
        best_r, best_q: the grid point with the lowest score.
        truth, seed, runs, steps: what the calibration drifters were.
    """

    r_values: tuple[float, ...]
    q_values: tuple[float, ...]
    score: NDArray[np.float64]
    dead_reckoning: float
    best_r: float
    best_q: float
    truth: tuple[str, ...]
    seed: int
    runs: int
    steps: tuple[int, ...]

    def to_markdown(self, corner: str = "") -> str:
        """The score grid as a markdown table (rows r, columns q; best in bold; ``corner`` in
        the top-left cell)."""
        return grid_table(self.score, self.r_values, self.q_values, (self.best_r, self.best_q), corner)


def length_score(rep: EvaluationReport, method: str) -> float:
    """Median over settings and log lengths of ``method``'s median final error (km)."""
    per_len = [
        [median(rep.errors(t, "length", c, method, "final_km")) for c in rep.configs("length")]
        for t in rep.config.truth
    ]
    return float(np.median(per_len))


def calibrate(
    layer: Layer,
    dt: float,
    *,
    r_values: Sequence[float] = (0.4, 0.6, 0.8, 0.95),
    q_values: Sequence[float] = (0.6, 0.7, 0.8, 0.9),
    truth: Sequence[str] = ("rk4-perturbed",),
    runs: int = 20,
    steps: Sequence[int] = (20, 40, 60, 80, 100),
    seed: int = 1000,
    progress: bool = False,
    chain_options: dict[str, Any] | None = None,
    **options: Any,
) -> CalibrationResult:
    """Choose the HMM's motion certainty ``r`` (a chain parameter) and compass accuracy ``q``.

    For every ``r`` the chain of ``layer`` is rebuilt (``build_chain(layer, dt, r=r,
    **chain_options)``); for every ``q`` experiment ``length`` is run with only the HMM and
    dead reckoning on ``runs`` drifters per length. The drifters depend only on ``seed`` (and
    the grid), so every grid point sees the same truths. Use a ``seed`` different from the
    evaluation's so that the parameters are chosen on other drifters than those reported.
    """
    from driftloc.model import make_model

    rs = tuple(float(r) for r in r_values)
    qs = tuple(float(q) for q in q_values)
    score = np.full((len(rs), len(qs)), np.nan, dtype=np.float64)
    dr = float("nan")
    for i, (r, chain) in enumerate(chains_by_r(layer, dt, rs, chain_options)):
        mdl = make_model(chain, name=f"calibration r={r:g}")
        for j, q in enumerate(qs):
            cfg = EvaluationConfig(
                runs=runs,
                steps=tuple(int(s) for s in steps),
                seed=seed,
                truth=tuple(truth),
                experiments=("length",),
                methods=("hmm", "dead_reckoning"),
                q=q,
                **options,
            )
            rep = run_evaluation(mdl, config=cfg, truth_layer=layer, progress=progress, examples=False)
            score[i, j] = length_score(rep, "hmm")
            if not math.isfinite(dr):
                dr = length_score(rep, "dead_reckoning")
    bi, bj = np.unravel_index(int(np.nanargmin(score)), score.shape)
    return CalibrationResult(
        r_values=rs,
        q_values=qs,
        score=score,
        dead_reckoning=dr,
        best_r=rs[int(bi)],
        best_q=qs[int(bj)],
        truth=tuple(truth),
        seed=int(seed),
        runs=int(runs),
        steps=tuple(int(s) for s in steps),
    )
