"""The member methods of the evaluation (driftloc.evaluation.methods.members): one member is the
single chain exactly; several members widen the regions the drifters are checked against."""

from __future__ import annotations

import numpy as np
import pytest

from driftloc.evaluation import run_evaluation
from driftloc.evaluation.config import EvaluationConfig
from driftloc.evaluation.methods.members import MemberSpec, member_methods

SINGLE = ("hmm", "hmm_end", "hmm_mean", "hmm_end_mean")


def _run(model, spec: MemberSpec, prefix: str):
    methods = member_methods(spec, prefix=prefix)
    cfg = EvaluationConfig.quick(
        truth=("rk4-perturbed",),
        experiments=("length",),
        methods=SINGLE + tuple(m.name for m in methods),
        particles=20,
    )
    return run_evaluation(model, config=cfg, progress=False, plugins=list(methods), examples=False)


def test_one_member_is_the_single_chain(tiny_model) -> None:
    rep = _run(tiny_model, MemberSpec(k=1, amplitude=0.05, length_km=5.0), "one")
    for single, member in zip(SINGLE, ("one", "one_end", "one_mean", "one_end_mean"), strict=True):
        a, b = rep.select(method=single), rep.select(method=member)
        assert len(a) == len(b) > 0
        np.testing.assert_allclose([r.final_km for r in b], [r.final_km for r in a], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose([r.mean_km for r in b], [r.mean_km for r in a], rtol=1e-6, atol=1e-9)
        assert [r.coverage for r in b] == pytest.approx([r.coverage for r in a], nan_ok=True)


def test_members_widen_the_regions(tiny_model) -> None:
    rep = _run(tiny_model, MemberSpec(k=5, amplitude=0.05, length_km=5.0), "five")
    assert rep.coverage("rk4-perturbed", "five_mean") >= rep.coverage("rk4-perturbed", "hmm_mean")
    assert all(np.isfinite(r.final_km) for r in rep.select(method="five"))
    with pytest.raises(ValueError, match="k >= 1"):
        member_methods(MemberSpec(k=0, amplitude=0.1, length_km=5.0))
