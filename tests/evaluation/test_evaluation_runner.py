"""The runner: start regions, per-run seeds, the API."""

from __future__ import annotations

import zlib
from dataclasses import replace

import numpy as np
import pytest

from driftloc.evaluation import EvaluationConfig, evaluation_regions, run_evaluation, run_seed
from driftloc.evaluation.runner import plan
from driftloc.evaluation.truth import SETTINGS


def test_evaluation_regions(tiny_model):
    regs, skipped = evaluation_regions(tiny_model.groups, min_cells=1)
    labels = [lab for lab, _ in regs]
    assert labels[0] == "B_1" and "B(1)" in labels and skipped == []
    for lab, cells in regs:
        assert all(tiny_model.groups.label_of(int(c)) == lab for c in cells[:5])
    regs, skipped = evaluation_regions(tiny_model.groups, min_cells=10_000)
    assert regs == [] and set(skipped) == set(labels)
    regs, skipped = evaluation_regions(tiny_model.groups, min_cells=1, max_regions=1)
    assert [lab for lab, _ in regs] == ["B_1"] and len(skipped) == len(labels) - 1


def test_run_seeds_are_stable():
    """The published runs depend on these exact seeds."""
    assert run_seed(0, "rk4", "length", "20", 3) == [0, 2, 1, 20, 3]
    assert run_seed(7, "chain", "region", "B(1)", 0) == [7, 1, 2, zlib.crc32(b"B(1)"), 0]
    assert run_seed(0, SETTINGS["rk4-layer"], "start", "start", 1) == [0, 4, 3, zlib.crc32(b"start"), 1]


def test_plan_orders_settings_then_experiments():
    cfg = EvaluationConfig(truth=("rk4", "chain"), steps=(5, 3), runs=2, region_runs=4, start_runs=6)
    items = plan(cfg, [("B_1", np.arange(3, dtype=np.int64))])
    assert [(p.setting, p.experiment, p.config, p.steps, p.runs) for p in items] == [
        ("rk4", "length", "5", 5, 2),
        ("rk4", "length", "3", 3, 2),
        ("rk4", "region", "B_1", 40, 4),
        ("rk4", "start", "start", 50, 6),
        ("chain", "length", "5", 5, 2),
        ("chain", "length", "3", 3, 2),
        ("chain", "region", "B_1", 40, 4),
        ("chain", "start", "start", 50, 6),
    ]


def test_run_evaluation_api(tiny_model):
    cfg = EvaluationConfig(runs=3, steps=[5], truth="chain,rk4-perturbed", experiments=("length",), particles=40)
    assert (cfg.truth, cfg.steps) == (("chain", "rk4-perturbed"), (5,))
    rep = run_evaluation(tiny_model, cfg, progress=False)
    assert rep.settings() == ["chain", "rk4-perturbed"]
    assert rep.configs("length") == ["5"]
    v = rep.errors("chain", "length", "5", "hmm", "final_km")
    assert v.shape == (3,) and np.all(v >= 0)
    # per-run seeds do not depend on what else is evaluated
    solo = run_evaluation(tiny_model, replace(cfg, truth=("rk4-perturbed",)), progress=False)
    np.testing.assert_array_equal(
        solo.errors("rk4-perturbed", "length", "5", "hmm", "summed_km"),
        rep.errors("rk4-perturbed", "length", "5", "hmm", "summed_km"),
    )
    with pytest.raises(ValueError, match="truth_layer"):
        run_evaluation(tiny_model, EvaluationConfig(runs=1, steps=(3,), truth="rk4-layer"), progress=False)
    with pytest.raises(ValueError, match="unknown truth"):
        run_evaluation(tiny_model, EvaluationConfig(runs=1, steps=(3,), truth="nonsense"), progress=False)
    with pytest.raises(ValueError, match="include 'hmm'"):
        EvaluationConfig(methods=("dead_reckoning",))
    with pytest.raises(ValueError, match="unknown metric"):
        rep.errors("chain", "length", "5", "hmm", "median_km")


def test_the_example_is_the_typical_drifter_of_the_middle_length(tiny_model):
    cfg = EvaluationConfig.quick(truth=("rk4",), experiments=("length",), steps=(4, 6, 8), particles=20)
    rep = run_evaluation(tiny_model, config=cfg, progress=False)
    (ex,) = rep.examples
    travel = [r.travel_km for r in rep.select(config="6", method="hmm")]
    assert ex.truth.n_steps == 6
    assert abs(ex.travel_km - np.median(travel)) == min(abs(t - np.median(travel)) for t in travel)
    assert set(ex.estimates) == set(cfg.methods)
    assert run_evaluation(tiny_model, config=cfg, progress=False, examples=False).examples == ()
