"""The prediction section's scoring (driftloc.evaluation.prediction): on truths drawn from the
model's own chain driftloc's 90 % region holds the truth about 90 % of the time (the prediction
is the chain's exact law, so anything else is a bug), the baselines' rows are what they claim,
and the summary and table follow the rows."""

from __future__ import annotations

import numpy as np
import pytest

from driftloc.cellmap import build_chain
from driftloc.evaluation.config import EvaluationConfig
from driftloc.evaluation.prediction import (
    PREDICTION_METHODS,
    evaluate_predictions,
    horizon_steps,
    prediction_context,
    prediction_table,
    run_prediction_evaluation,
    summarise_predictions,
)
from driftloc.evaluation.truth import chain_ocean, model_field_ocean


def test_coverage_is_calibrated_on_the_chains_own_truth(wcofs_layer):
    closed = build_chain(wcofs_layer, dt=43200.0, edges="closed")  # no truth is redrawn: no selection
    ctx = prediction_context(closed, EvaluationConfig())
    rows = evaluate_predictions(
        ctx, {"chain": chain_ocean(ctx)}, drifters=80, horizons_days=(1.0, 3.0), particles=20, seed=3
    )
    ours = [r for r in rows if r.method == "driftloc"]
    assert len(ours) == 160
    coverage = np.mean([r.covered for r in ours])
    assert 0.8 <= coverage <= 1.0, coverage  # 0.9 +- 3 binomial sd at n = 160 is 0.83..0.97
    assert all(r.area_km2 > 0 for r in ours)


def test_rows_of_each_method(wcofs_chain):
    ctx = prediction_context(wcofs_chain, EvaluationConfig(diffusivity=0.0))
    rows = evaluate_predictions(ctx, {"rk4": model_field_ocean(ctx)}, drifters=3, horizons_days=(1.0,), particles=50)
    assert [r.method for r in rows] == list(PREDICTION_METHODS) * 3
    for r in rows:
        if r.method == "advection":
            assert r.covered is None and r.area_km2 is None and r.distance_ml_km == r.distance_mean_km
            # the truth is the same RK4 without diffusion from the same fix: advection hits it
            assert r.distance_ml_km < 1.0
        else:
            assert isinstance(r.covered, bool) and r.area_km2 is not None
    summary = summarise_predictions(rows)
    assert [(s.method, s.n) for s in summary] == [(m, 3) for m in PREDICTION_METHODS]
    ours = next(s for s in summary if s.method == "driftloc")
    assert ours.median_ml_km == pytest.approx(float(np.median([r.distance_ml_km for r in rows if r.method == "driftloc"])))
    table = prediction_table(summary)
    assert table.count("\n") == 2 + len(summary) - 1 and "| rk4 | 1 d | advection | 3 |" in table


def test_horizons_in_model_steps_and_unknown_settings(wcofs_chain):
    assert horizon_steps((1, 3, 5, 10), 43200.0).tolist() == [2, 6, 10, 20]
    with pytest.raises(ValueError, match="unknown truth setting"):
        run_prediction_evaluation(wcofs_chain, ["no-such"], EvaluationConfig())
