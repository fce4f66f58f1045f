"""Public decoding (viterbi, forward_backward, path_log_probability) against the plain reference
decoder (tests/hmm/reference.py) and hmmlearn; impossible logs, back-pointer width, time-varying
chains, the blocked schedule, bad inputs."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from driftloc.analysis import Groups
from driftloc.cellmap import Chain
from driftloc.errors import ImpossibleLogError
from driftloc.hmm import CompassHMM, Emission, forward_backward, path_log_probability, start_distribution, viterbi
from tests.hmm import reference
from tests.hmm.models import (
    PERFECT,
    eastward_line,
    hmmlearn_model,
    make_chain,
    random_chain,
    regular_grid,
    simulate,
)
from tests.support.hypothesis_profiles import examples

SETTINGS = settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.too_slow])

# ---------------------------------------------------------------------------------------------
# against the reference decoder
# ---------------------------------------------------------------------------------------------


def reference_problem(seed: int, kind: str, use_end: bool) -> dict[str, Any]:
    """A random chain of 3..20 cells and 1..3 records, a compass model, a log of 1..30
    readings, a sparse start, an optional soft end fix and a start record."""
    rng = np.random.default_rng(seed + 1000)
    ny, nx = [(1, 3), (2, 2), (1, 4), (2, 3), (3, 3), (3, 4), (4, 5)][seed % 7]
    chain = random_chain(seed, ny, nx, n_records=1 + seed % 3, density=float(rng.uniform(0.2, 0.8)))
    emission = Emission(kind=kind, q=float(rng.uniform(0.3, 0.9)))
    T = int(rng.integers(1, 31))
    pi = rng.random(chain.n) * (rng.random(chain.n) < 0.7)
    pi[rng.integers(0, chain.n)] += 0.1
    return {
        "chain": chain,
        "emission": emission,
        "obs": rng.integers(0, 9, T).astype(np.int8),
        "pi": pi,
        "end": -rng.exponential(2.0, chain.n) if use_end else None,
        "rec": int(rng.integers(0, len(chain.P))),
    }


@SETTINGS
@given(
    seed=st.integers(0, 10_000),
    kind=st.sampled_from(["move", "flow"]),
    use_end=st.booleans(),
    threads=st.sampled_from([1, 2, 3]),
    block_steps=st.sampled_from([None, 1, 3]),
)
def test_viterbi_equals_reference(seed: int, kind: str, use_end: bool, threads: int, block_steps: int | None) -> None:
    """The fast Viterbi's log-probability is the reference's maximum (up to the float32
    rounding of log P it optimises), and its path has that probability by the reference's own
    scoring, for every thread count and block length."""
    pb = reference_problem(seed, kind, use_end)
    chain, em, obs, pi, end, rec = (pb[k] for k in ("chain", "emission", "obs", "pi", "end", "rec"))
    best, _ = reference.viterbi(chain, em, obs, pi, end, rec)
    hmm = CompassHMM(chain, em)
    res = viterbi(hmm, obs, pi, end_log=end, start_record=rec, threads=threads, block_steps=block_steps)
    assert res.path.shape == (obs.size + 1,) and res.path.dtype == np.int64
    assert res.log_probability == pytest.approx(best, abs=1e-6 * (obs.size + 1))
    # the returned path really has the returned probability (ties may pick another argmax)
    assert reference.path_log_probability(chain, em, obs, pi, res.path, end, rec) == pytest.approx(
        res.log_probability, abs=1e-9
    )
    own = path_log_probability(hmm, obs, pi, res.path, end_log=end, start_record=rec)
    assert own == pytest.approx(res.log_probability, abs=1e-12)


@SETTINGS
@given(
    seed=st.integers(0, 10_000),
    kind=st.sampled_from(["move", "flow"]),
    use_end=st.booleans(),
    method=st.sampled_from(["fused", "checkpointed"]),
    threads=st.sampled_from([1, 2]),
)
def test_forward_backward_equals_reference(seed: int, kind: str, use_end: bool, method: str, threads: int) -> None:
    """Log-likelihood, dense marginals, final marginal, MAP probability and the marginal of a
    given path equal the reference's, for both methods."""
    pb = reference_problem(seed, kind, use_end)
    chain, em, obs, pi, end, rec = (pb[k] for k in ("chain", "emission", "obs", "pi", "end", "rec"))
    log_lik, marg = reference.forward_backward(chain, em, obs, pi, end, rec)
    _, best = reference.viterbi(chain, em, obs, pi, end, rec)
    post = forward_backward(
        CompassHMM(chain, em),
        obs,
        pi,
        end_log=end,
        start_record=rec,
        marginals=True,
        path=best,
        method=method,
        threads=threads,
    )
    steps = np.arange(obs.size + 1)
    assert post.log_likelihood == pytest.approx(log_lik, rel=1e-10, abs=1e-9)
    assert post.marginals is not None and post.marginals.shape == (obs.size + 1, chain.n)
    np.testing.assert_allclose(post.marginals, marg, atol=1e-6)  # float32
    np.testing.assert_allclose(post.marginals.sum(axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(post.final, marg[-1], atol=1e-12)
    np.testing.assert_allclose(post.map_prob, marg.max(axis=1), atol=1e-12)
    assert post.path_prob is not None
    np.testing.assert_allclose(post.path_prob, marg[steps, best], atol=1e-12)


@pytest.mark.parametrize("method", ["fused", "checkpointed"])
def test_forward_backward_on_a_longer_log(method: str) -> None:
    """T = 30 spans several checkpoint blocks (K = 6) and both records of the chain."""
    chain = random_chain(7, 2, 3, n_records=2, density=0.5)
    hmm = CompassHMM(chain)
    rng = np.random.default_rng(3)
    T = 30
    obs = rng.integers(0, 9, T).astype(np.int8)
    pi = np.full(chain.n, 1.0 / chain.n)
    end = -rng.exponential(1.0, chain.n)
    log_lik, marg = reference.forward_backward(chain, hmm.emission, obs, pi, end)
    post = forward_backward(hmm, obs, pi, end_log=end, marginals=True, method=method)
    assert post.log_likelihood == pytest.approx(log_lik, rel=1e-10)
    assert post.marginals is not None
    for t in range(T + 1):
        np.testing.assert_allclose(post.marginals[t], marg[t], atol=1e-6)


# ---------------------------------------------------------------------------------------------
# hmmlearn
# ---------------------------------------------------------------------------------------------


@settings(max_examples=examples(25), deadline=None)
@given(seed=st.integers(0, 10_000))
def test_viterbi_and_likelihood_equal_hmmlearn(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ny, nx = int(rng.integers(1, 4)), int(rng.integers(2, 6))
    chain = random_chain(seed, ny, nx, density=float(rng.uniform(0.2, 0.8)))
    hmm = CompassHMM(chain, Emission(kind="flow"))
    T = int(rng.integers(1, 25))
    obs = rng.integers(0, 9, T).astype(np.int8)
    pi = rng.random(chain.n) + 0.01
    model = hmmlearn_model(hmm, pi)
    X = np.append(obs, 9).reshape(-1, 1)
    their_lp, their_path = model.decode(X, algorithm="viterbi")
    shift = (T + 1) * np.log(0.5)
    ours = viterbi(hmm, obs, pi)
    assert ours.log_probability + shift == pytest.approx(their_lp, abs=1e-8)
    theirs_in_ours = path_log_probability(hmm, obs, pi, their_path)
    assert theirs_in_ours + shift == pytest.approx(their_lp, abs=1e-8)
    post = forward_backward(hmm, obs, pi, marginals=True)
    assert post.log_likelihood + shift == pytest.approx(model.score(X), abs=1e-8)
    np.testing.assert_allclose(post.marginals, model.predict_proba(X), atol=1e-6)


def test_flow_emission_on_the_sample_equals_hmmlearn(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, _, _ = wcofs
    hmm = CompassHMM(chain, Emission(kind="flow"))
    path, obs = simulate(chain, 800, 15, seed=6)
    pi = np.eye(chain.n)[800]
    model = hmmlearn_model(hmm, pi)
    their_lp, _ = model.decode(np.append(obs, 9).reshape(-1, 1), algorithm="viterbi")
    ours = viterbi(hmm, obs, pi)
    assert ours.log_probability + 16 * np.log(0.5) == pytest.approx(their_lp, abs=1e-8)


# ---------------------------------------------------------------------------------------------
# impossible logs, back-pointer width, time-varying chains, the blocked schedule, bad inputs
# ---------------------------------------------------------------------------------------------


def test_impossible_log_names_the_step() -> None:
    hmm = CompassHMM(eastward_line(), PERFECT)
    pi = np.eye(6)[0]
    obs = np.array([2, 2, 6, 2], dtype=np.int8)  # E E W E
    with pytest.raises(ImpossibleLogError, match="step 2") as info:
        viterbi(hmm, obs, pi)
    assert info.value.step == 2
    with pytest.raises(ImpossibleLogError) as info2:
        forward_backward(hmm, obs, pi)
    assert info2.value.step == 2
    # E then idle: from cell 1 the only move is east, so idle is impossible at step 1
    with pytest.raises(ImpossibleLogError) as info3:
        viterbi(hmm, np.array([2, 8], dtype=np.int8), pi)
    assert info3.value.step == 1
    # a possible log on the same model
    res = viterbi(hmm, np.array([2, 2, 2], dtype=np.int8), pi)
    np.testing.assert_array_equal(res.path, [0, 1, 2, 3])
    assert res.log_probability == pytest.approx(0.0)


def test_unreachable_end_fix_is_impossible() -> None:
    hmm = CompassHMM(eastward_line(), PERFECT)
    end = np.full(6, -np.inf)
    end[5] = 0.0  # must end in cell 5, but two steps from cell 0 reach cell 2
    with pytest.raises(ImpossibleLogError, match="end fix") as info:
        viterbi(hmm, np.array([2, 2], dtype=np.int8), np.eye(6)[0], end_log=end)
    assert info.value.step == 1
    with pytest.raises(ImpossibleLogError, match="end fix"):
        forward_backward(hmm, np.array([2, 2], dtype=np.int8), np.eye(6)[0], end_log=end)


def test_wide_in_degree_uses_uint16_slots() -> None:
    """300 cells all flowing into cell 0: slots up to 299 need 16 bits."""
    n = 300
    P = np.zeros((n, n))
    P[:, 0] = 1.0
    chain = make_chain(regular_grid(1, n), [P])
    hmm = CompassHMM(chain, Emission())
    assert hmm.predecessors(0).max_indegree == n
    pi = np.eye(n)[290]
    res = viterbi(hmm, np.array([6, 8], dtype=np.int8), pi)  # W then idle
    np.testing.assert_array_equal(res.path, [290, 0, 0])
    assert res.log_probability == pytest.approx(np.log(0.8) + np.log(0.8))


def test_time_varying_chain_uses_each_record() -> None:
    """Record 0 moves everything east, record 1 everything north, record 2 keeps still."""
    grid = regular_grid(3, 3)
    n = grid.n
    east = np.zeros((n, n))
    north = np.zeros((n, n))
    still = np.eye(n)
    for c in range(n):
        iy, ix = divmod(c, 3)
        east[c, iy * 3 + min(ix + 1, 2)] = 1.0
        north[c, min(iy + 1, 2) * 3 + ix] = 1.0
    chain = make_chain(grid, [east, north, still])
    hmm = CompassHMM(chain, PERFECT)
    pi = np.eye(n)[0]
    res = viterbi(hmm, np.array([2, 0, 8, 8], dtype=np.int8), pi)  # E, N, idle, idle (held)
    np.testing.assert_array_equal(res.path, [0, 1, 4, 4, 4])
    # starting at record 1 the first move is north
    res1 = viterbi(hmm, np.array([0, 8], dtype=np.int8), pi, start_record=1)
    np.testing.assert_array_equal(res1.path, [0, 3, 3])
    # the frozen reading of the same log (record 0 only) is impossible
    frozen = CompassHMM(make_chain(grid, [east]), PERFECT)
    with pytest.raises(ImpossibleLogError) as info:
        viterbi(frozen, np.array([2, 0], dtype=np.int8), pi)
    assert info.value.step == 1
    post = forward_backward(hmm, np.array([2, 0, 8], dtype=np.int8), pi, marginals=True)
    np.testing.assert_allclose(post.marginals[:, [0, 1, 4, 4]].diagonal(), 1.0)


@pytest.mark.parametrize(("threads", "block_steps"), [(1, 1), (1, 5), (2, 1), (2, 3), (3, 8), (7, 4)])
def test_blocked_schedule_matches_plain_sweeps(
    wcofs: tuple[Chain, Groups, CompassHMM], threads: int, block_steps: int
) -> None:
    """Parts and blocks (trapezoids with overlaps, wavefronts) give the step-by-step result."""
    chain, _, hmm = wcofs
    assert hmm.predecessors(0).halo > 0
    path, obs = simulate(chain, 850, 23, seed=11)
    obs = obs.copy()
    obs[::4] = (obs[::4] + 1) % 9  # some wrong readings
    pi = start_distribution(chain.grid, float(chain.grid.lon[850]), float(chain.grid.lat[850]), "neighbourhood", ring=3)
    ref = viterbi(hmm, obs, pi, threads=1, block_steps=1)
    got = viterbi(hmm, obs, pi, threads=threads, block_steps=block_steps)
    assert got.log_probability == ref.log_probability
    np.testing.assert_array_equal(got.path, ref.path)


@SETTINGS
@given(seed=st.integers(0, 10_000), threads=st.integers(2, 5), block_steps=st.integers(1, 6))
def test_blocked_schedule_on_random_chains(seed: int, threads: int, block_steps: int) -> None:
    chain = random_chain(seed, 3, 5, n_records=2, density=0.2)
    hmm = CompassHMM(chain)
    rng = np.random.default_rng(seed)
    obs = rng.integers(0, 9, int(rng.integers(1, 15))).astype(np.int8)
    pi = rng.random(chain.n)
    ref = viterbi(hmm, obs, pi, threads=1, block_steps=1)
    got = viterbi(hmm, obs, pi, threads=threads, block_steps=block_steps)
    assert got.log_probability == ref.log_probability
    post1 = forward_backward(hmm, obs, pi, threads=1, marginals=True)
    post2 = forward_backward(hmm, obs, pi, threads=threads, marginals=True)
    np.testing.assert_allclose(post2.marginals, post1.marginals, atol=1e-6)


def test_impossible_step_found_inside_blocks() -> None:
    hmm = CompassHMM(eastward_line(12), PERFECT)
    obs = np.array([2] * 6 + [6] + [2] * 3, dtype=np.int8)  # dies at step 6
    for threads, k in ((1, 4), (2, 3), (3, 8), (1, 1)):
        with pytest.raises(ImpossibleLogError) as info:
            viterbi(hmm, obs, np.eye(12)[0], threads=threads, block_steps=k)
        assert info.value.step == 6


def test_bad_inputs() -> None:
    hmm = CompassHMM(eastward_line())
    pi = np.eye(6)[0]
    with pytest.raises(ValueError, match="non-empty"):
        viterbi(hmm, np.array([], dtype=np.int8), pi)
    with pytest.raises(ValueError, match="not a symbol"):
        viterbi(hmm, np.array([2, 9]), pi)
    with pytest.raises(ValueError, match="shape"):
        viterbi(hmm, np.array([2]), np.ones(5))
    with pytest.raises(ValueError, match="no mass"):
        viterbi(hmm, np.array([2]), np.zeros(6))
    with pytest.raises(ValueError, match="start_record"):
        viterbi(hmm, np.array([2]), pi, start_record=3)
    with pytest.raises(ValueError, match="dense marginals"):
        forward_backward(hmm, np.array([2, 2]), pi, marginals=True, max_dense=10)
    with pytest.raises(ValueError, match="another"):
        viterbi(hmm, np.array([2]), pi, emission=Emission(q=0.5))
    with pytest.raises(ValueError, match="threads"):
        viterbi(hmm, np.array([2]), pi, threads=0)
    with pytest.raises(ValueError, match="block_steps"):
        viterbi(hmm, np.array([2]), pi, block_steps=0)


# ---------------------------------------------------------------------------------------------
# credible regions
# ---------------------------------------------------------------------------------------------


def test_marginals_sum_to_one_on_the_sample(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, _, hmm = wcofs
    path, obs = simulate(chain, 800, 40, seed=5)
    pi = start_distribution(chain.grid, float(chain.grid.lon[800]), float(chain.grid.lat[800]), "neighbourhood", ring=2)
    post = forward_backward(hmm, obs, pi, marginals=True, path=path)
    assert post.marginals is not None
    np.testing.assert_allclose(post.marginals.sum(axis=1), 1.0, atol=1e-5)
    summary = forward_backward(hmm, obs, pi, path=path)
    assert summary.marginals is None
    np.testing.assert_allclose(summary.credible_area_km2, post.credible_area_km2, rtol=1e-9)
    np.testing.assert_allclose(summary.path_prob, post.marginals[np.arange(41), path], atol=1e-6)
    assert np.all(summary.path_prob > 0)  # the true path is always possible
