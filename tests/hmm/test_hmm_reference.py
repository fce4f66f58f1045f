"""The reference decoder itself (tests/hmm/reference.py) against enumerating every path of tiny
problems: its maximum, its path, its log-likelihood and marginals."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from driftloc.hmm import CompassHMM
from tests.hmm import reference
from tests.hmm.models import random_problem
from tests.support.hypothesis_profiles import examples

SETTINGS = settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.too_slow])


def brute_force(
    hmm: CompassHMM, obs: np.ndarray, pi: np.ndarray, end_log: np.ndarray | None, start_record: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """All paths ``(M, T + 1)`` and their joint log-probabilities ``(M,)``, one product per path."""
    n, T = hmm.n, obs.size
    paths = np.array(list(itertools.product(range(n), repeat=T + 1)), dtype=np.int64)
    recs = [min(start_record + t, len(hmm.chain.P) - 1) for t in range(T)]  # Chain.transition
    with np.errstate(divide="ignore"):
        lp = np.log(pi[paths[:, 0]])
        for t in range(T):
            P = hmm.chain.P[int(recs[t])].toarray()
            a, b = paths[:, t], paths[:, t + 1]
            sym = hmm.emission.edge_symbols(hmm.chain, int(recs[t]), a, b)
            lp = lp + np.log(P[a, b]) + hmm.logQ[sym, obs[t]]
    if end_log is not None:
        lp = lp + end_log[paths[:, -1]]
    return paths, lp


@SETTINGS
@given(seed=st.integers(0, 10_000), kind=st.sampled_from(["move", "flow"]), use_end=st.booleans())
def test_reference_equals_enumeration(seed: int, kind: str, use_end: bool) -> None:
    hmm, obs, pi = random_problem(seed, kind)
    chain, em = hmm.chain, hmm.emission
    rng = np.random.default_rng(seed)
    end = -rng.exponential(2.0, hmm.n) if use_end else None
    rec = int(rng.integers(0, len(chain.P)))
    paths, lp = brute_force(hmm, obs, pi / pi.sum(), end, rec)
    best, path = reference.viterbi(chain, em, obs, pi, end, rec)
    assert best == pytest.approx(lp.max(), abs=1e-12)
    assert reference.path_log_probability(chain, em, obs, pi, path, end, rec) == pytest.approx(best, abs=1e-12)
    k = int(np.flatnonzero(np.all(paths == path, axis=1))[0])
    assert lp[k] == pytest.approx(best, abs=1e-12)
    w = np.exp(lp)
    total = w.sum()
    log_lik, marg = reference.forward_backward(chain, em, obs, pi, end, rec)
    assert log_lik == pytest.approx(np.log(total), abs=1e-12)
    for t in range(obs.size + 1):
        np.testing.assert_allclose(marg[t], np.bincount(paths[:, t], weights=w, minlength=hmm.n) / total, atol=1e-12)


def test_reference_refuses_an_impossible_log() -> None:
    hmm, obs, pi = random_problem(3, "move")
    end = np.full(hmm.n, -np.inf)
    assert reference.viterbi(hmm.chain, hmm.emission, obs, pi, end)[0] == -np.inf
    with pytest.raises(ValueError, match="impossible"):
        reference.forward_backward(hmm.chain, hmm.emission, obs, pi, end)
