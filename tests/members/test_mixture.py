"""Localization exact over the member, against brute force: every member (or member sequence)
and every cell path of a tiny chain enumerated densely, the joint probability written out from
the model's definition (matrices, confusion matrix, the symbol of a move), summed."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp

from driftloc.cellmap import Chain
from driftloc.compass import N_SYMBOLS, move_direction
from driftloc.hmm import CompassHMM, Emission
from driftloc.members.mixture import MemberInput, member_input, mixture_posterior
from driftloc.members.switching import switching_posterior
from tests.hmm.models import random_chain, tiny_log

OUT = -1  # the outside state in the brute force


def brute_force(
    chains: list[Chain],
    emission: Emission,
    obs: np.ndarray,
    pi: np.ndarray,
    end_log: np.ndarray | None,
    prior: np.ndarray,
    switch: float | None,
    outside: bool = False,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """``(log p(o), (T + 1, N) marginals, (T + 1,) outside probability, (K,) member posterior)``
    (the member at the last step for ``switch``; ``None``: one member for the whole log)."""
    n, T, K = chains[0].n, obs.size, len(chains)
    Q = emission.matrix()
    states = list(range(n)) + ([OUT] if outside else [])
    rho = prior / prior.sum()
    p0 = pi / pi.sum()

    def move(k: int, t: int, i: int, j: int) -> float:
        c = chains[k]
        P = c.P[min(t, len(c.P) - 1)]
        if i == OUT:
            return 1.0 / N_SYMBOLS if j == OUT else 0.0
        if j == OUT:
            left = 1.0 - P[i].sum() if outside else 0.0
            return left / N_SYMBOLS
        pij = P[i, j]
        if pij == 0:
            return 0.0
        sym = int(move_direction(c.grid, np.array([i]), np.array([j]))[0])
        return pij * Q[sym, int(obs[t])]

    sequences = (
        [tuple([k] * (T + 1)) for k in range(K)] if switch is None else list(itertools.product(range(K), repeat=T + 1))
    )
    total = 0.0
    marg = np.zeros((T + 1, n))
    out = np.zeros(T + 1)
    member = np.zeros(K)
    for ks in sequences:
        w_members = rho[ks[0]]
        if switch is not None:
            for a, b in zip(ks[:-1], ks[1:], strict=True):
                w_members *= (1 - switch) * (a == b) + switch * rho[b]
        if w_members == 0:
            continue
        for path in itertools.product(states, repeat=T + 1):
            if path[0] == OUT:
                continue
            p = w_members * p0[path[0]]
            for t in range(T):
                p *= move(ks[t + 1], t, path[t], path[t + 1])
                if p == 0:
                    break
            if p == 0:
                continue
            if end_log is not None:
                p *= 0.0 if path[-1] == OUT else np.exp(end_log[path[-1]])
            total += p
            member[ks[-1]] += p
            for t, x in enumerate(path):
                if x == OUT:
                    out[t] += p
                else:
                    marg[t, x] += p
    return float(np.log(total)), marg / total, out / total, member / total


def problem(
    seed: int, leaking: bool = False
) -> tuple[list[Chain], Emission, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    rng = np.random.default_rng(seed)
    ny, nx = [(1, 3), (2, 2), (1, 4)][seed % 3]
    records = 1 + seed % 2
    chains = [random_chain(100 * seed + k, ny, nx, n_records=records) for k in range(1 + seed % 2 + 1)]
    if leaking:
        out = []
        for c in chains:
            keep = [np.where(rng.random(c.n) < 0.6, rng.uniform(0.6, 1.0, c.n), 1.0) for _ in c.P]
            P = tuple(sp.csr_matrix(sp.diags(kp) @ M) for M, kp in zip(c.P, keep, strict=True))
            out.append(replace(c, P=P, exit=tuple(1.0 - np.asarray(M.sum(axis=1)).ravel() for M in P), edges="open"))
        chains = out
    T = 3
    obs = rng.integers(0, 9, T).astype(np.int8)
    pi = rng.random(chains[0].n) + 0.05
    end = np.log(rng.random(chains[0].n) + 0.01) if seed % 3 != 1 else None
    prior = rng.random(len(chains)) + 0.2
    return chains, Emission(q=float(rng.uniform(0.4, 0.9))), obs, pi, end, prior


@pytest.mark.parametrize("seed", range(6))
def test_persistent_mixture_matches_brute_force(seed: int) -> None:
    chains, em, obs, pi, end, prior = problem(seed)
    inputs = [MemberInput(CompassHMM(c, em), obs, pi, end) for c in chains]
    got = mixture_posterior(inputs, prior, chains[0].n)
    ll, marg, out, member = brute_force(chains, em, obs, pi, end, prior, None)
    assert got.log_likelihood == pytest.approx(ll, rel=1e-9)
    np.testing.assert_allclose(got.weights, member, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(got.marginals, marg, rtol=1e-5, atol=1e-7)  # float32 member marginals
    assert np.all(got.outside == 0)
    assert got.best == int(np.argmax(member))
    # the no-switch block chain is the same model
    sw = switching_posterior(inputs, prior, chains[0].n, 0.0)
    assert sw.log_likelihood == pytest.approx(ll, rel=1e-9)
    np.testing.assert_allclose(sw.marginals, marg, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sw.weights, member, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("switch", [0.15, 0.6])
def test_switching_member_matches_brute_force(seed: int, switch: float) -> None:
    chains, em, obs, pi, end, prior = problem(seed)
    inputs = [MemberInput(CompassHMM(c, em), obs, pi, end) for c in chains]
    got = switching_posterior(inputs, prior, chains[0].n, switch)
    ll, marg, out, member = brute_force(chains, em, obs, pi, end, prior, switch)
    assert got.log_likelihood == pytest.approx(ll, rel=1e-9)
    np.testing.assert_allclose(got.marginals, marg, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got.weights, member, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 2, 4])
def test_open_chains_with_the_outside_state(seed: int) -> None:
    """Members that leak: each decoded with its own ghost cells (mixture) or with one shared
    outside state (block chain), against a brute force with one explicit outside state."""
    chains, em, obs, pi, _, prior = problem(seed, leaking=True)
    log = tiny_log(chains[0], obs, start_cell=1)
    start = np.zeros(chains[0].n)
    start[1] = 1.0
    inputs = [member_input(CompassHMM(c, em), log, start, outside=True) for c in chains]
    assert all(mi.cell_of is not None for mi in inputs)
    ll, marg, out, member = brute_force(chains, em, obs, start, None, prior, None, outside=True)
    got = mixture_posterior(inputs, prior, chains[0].n)
    assert got.log_likelihood == pytest.approx(ll, rel=1e-9)
    np.testing.assert_allclose(got.outside, out, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(got.marginals, marg, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(got.weights, member, rtol=1e-6)
    sw = switching_posterior(inputs, prior, chains[0].n, 0.3)
    ll_s, marg_s, out_s, member_s = brute_force(chains, em, obs, start, None, prior, 0.3, outside=True)
    assert sw.log_likelihood == pytest.approx(ll_s, rel=1e-9)
    np.testing.assert_allclose(sw.outside, out_s, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sw.marginals, marg_s, rtol=1e-9, atol=1e-12)
    regions = got.credible_regions(0.999)
    assert any(-1 in r for r in regions[1:]) == bool(np.any(out[1:] > 1e-3))


def test_a_member_that_cannot_explain_the_log_gets_no_weight() -> None:
    chains, em, obs, pi, _, prior = problem(0)
    n = chains[0].n
    stuck = replace(chains[0], P=tuple(type(M)(np.eye(n)) for M in chains[0].P))
    perfect = Emission(q=1.0, p_idle=0.0, floor=0.0, q_idle=1.0)
    moving = np.array([0, 2, 4], dtype=np.int8)  # never idle: impossible for a chain that stays
    inputs = [MemberInput(CompassHMM(c, perfect), moving, np.ones(n)) for c in (stuck, *chains[1:])]
    try:
        got = mixture_posterior(inputs, np.ones(len(inputs)), n)
    except Exception as exc:  # every member impossible: the first member's error
        assert "impossible" in str(exc)
        return
    assert got.weights[0] == 0.0 and got.member_log_likelihood[0] == -np.inf
