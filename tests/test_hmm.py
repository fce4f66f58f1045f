"""The compass HMM: Viterbi and forward-backward against brute force and hmmlearn, start and end
fixes, impossible logs, time-varying chains, localize() and its GeoJSON."""

from __future__ import annotations

import itertools
import json
from datetime import timedelta
from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from driftloc.analysis import Groups, analyze
from driftloc.cellmap import Chain, build_chain
from driftloc.cells import CellGrid
from driftloc.compass import IDLE, SYMBOLS
from driftloc.errors import ImpossibleLogError, LogError
from driftloc.geo import LocalProjection
from driftloc.hmm import (
    CompassHMM,
    Emission,
    credible_region,
    end_log_weights,
    forward_backward,
    localize,
    path_log_probability,
    start_distribution,
    viterbi,
)
from driftloc.log import CompassLog
from driftloc.roms import read_layer

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# ---------------------------------------------------------------------------------------------
# tiny models
# ---------------------------------------------------------------------------------------------


def regular_grid(ny: int, nx: int, cell_m: float = 1000.0) -> CellGrid:
    iy, ix = np.divmod(np.arange(ny * nx, dtype=np.int64), nx)
    proj = LocalProjection(-124.0, 44.0)
    x = (ix * cell_m).astype(np.float64)
    y = (iy * cell_m).astype(np.float64)
    lon, lat = proj.inverse(x, y)
    return CellGrid(
        shape=(ny, nx),
        index=np.arange(ny * nx, dtype=np.int64),
        lon=lon,
        lat=lat,
        x=x,
        y=y,
        dx=np.full(ny * nx, cell_m),
        dy=np.full(ny * nx, cell_m),
        projection=proj,
    )


def make_chain(
    grid: CellGrid, mats: list[np.ndarray], u: np.ndarray | None = None, v: np.ndarray | None = None, dt: float = 3600.0
) -> Chain:
    n_rec = len(mats)
    n = grid.n
    u = np.zeros((n_rec, n)) if u is None else u
    v = np.zeros((n_rec, n)) if v is None else v
    step = np.timedelta64(int(dt), "s")
    times = np.datetime64("2024-01-01T00:00:00", "s") + np.arange(n_rec) * step
    return Chain(
        grid=grid,
        P=tuple(sp.csr_matrix(m) for m in mats),
        u=u,
        v=v,
        times=times,
        dt=dt,
        r=0.8,
        rule="test",
        boundary="flow",
        samples=1,
        depth=0.0,
    )


def random_chain(seed: int, ny: int, nx: int, n_records: int = 1, density: float = 0.4) -> Chain:
    """Random sparse row-stochastic matrices (every row has >= 1 entry) and random currents."""
    rng = np.random.default_rng(seed)
    grid = regular_grid(ny, nx)
    n = grid.n
    mats = []
    for _ in range(n_records):
        mask = rng.random((n, n)) < density
        mask[np.arange(n), rng.integers(0, n, n)] = True
        w = np.where(mask, rng.random((n, n)) + 0.05, 0.0)
        mats.append(w / w.sum(axis=1, keepdims=True))
    u = rng.normal(0.0, 0.3, (n_records, n))
    v = rng.normal(0.0, 0.3, (n_records, n))
    return make_chain(grid, mats, u, v)


def brute_force(
    hmm: CompassHMM, obs: np.ndarray, pi: np.ndarray, end_log: np.ndarray | None, start_record: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """All paths ``(M, T + 1)`` and their joint log-probabilities ``(M,)``."""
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


def random_problem(seed: int, kind: str) -> tuple[CompassHMM, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed + 1000)
    ny, nx = [(1, 3), (2, 2), (1, 4), (2, 3)][seed % 4]
    chain = random_chain(seed, ny, nx, n_records=1 + seed % 3)
    T = int(rng.integers(1, 5))
    obs = rng.integers(0, 9, T).astype(np.int8)
    pi = rng.random(chain.n) * (rng.random(chain.n) < 0.7)
    pi[rng.integers(0, chain.n)] += 0.1
    return CompassHMM(chain, Emission(kind=kind, q=float(rng.uniform(0.3, 0.9)))), obs, pi


# ---------------------------------------------------------------------------------------------
# emission model
# ---------------------------------------------------------------------------------------------


def test_default_emission_matrix() -> None:
    em = Emission()
    Q = em.matrix()
    assert Q.shape == (9, 9)
    np.testing.assert_allclose(Q.sum(axis=1), 1.0, atol=1e-15)
    assert np.all(Q > 0)
    for s in range(8):
        assert Q[s, s] == pytest.approx(0.8)
        assert Q[s, (s + 1) % 8] == pytest.approx(em.neighbour_probability)
        assert Q[s, (s - 1) % 8] == pytest.approx(em.neighbour_probability)
        assert Q[s, (s + 4) % 8] == pytest.approx(0.005)
        assert Q[s, IDLE] == pytest.approx(0.02)
        # the adjacent sectors are more likely than any other wrong reading
        others = np.delete(Q[s], [s, (s + 1) % 8, (s - 1) % 8])
        assert Q[s, (s + 1) % 8] > others.max()
    assert Q[IDLE, IDLE] == pytest.approx(0.8)
    np.testing.assert_allclose(Q[IDLE, :8], 0.025)


def test_emission_validation() -> None:
    with pytest.raises(ValueError, match="kind"):
        Emission(kind="gps")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="exceeds 1"):
        Emission(q=0.95, p_idle=0.05, floor=0.01)
    with pytest.raises(ValueError, match="q must be a probability"):
        Emission(q=1.5)
    with pytest.raises(ValueError, match="idle_fraction"):
        Emission(idle_fraction=-1.0)
    Q = Emission(q=1.0, p_idle=0.0, floor=0.0, q_idle=1.0).matrix()
    np.testing.assert_array_equal(Q, np.eye(9))


def test_flow_symbols() -> None:
    grid = regular_grid(1, 4, cell_m=1000.0)
    u = np.array([[0.5, 0.0, 0.1, -0.5]])  # m/s; dt = 3600 s: 1800 m, 0, 360 m, -1800 m
    v = np.array([[0.0, 0.5, 0.0, -0.5]])
    chain = make_chain(grid, [np.eye(4)], u, v)
    sym = Emission(kind="flow").state_symbols(chain, 0)
    assert [SYMBOLS[s] for s in sym] == ["E", "N", "idle", "SW"]
    # a smaller idle fraction lets the slow cell read its direction
    assert SYMBOLS[Emission(kind="flow", idle_fraction=0.3).state_symbols(chain, 0)[2]] == "E"


# ---------------------------------------------------------------------------------------------
# Viterbi and forward-backward against brute force
# ---------------------------------------------------------------------------------------------


@SETTINGS
@given(seed=st.integers(0, 10_000), kind=st.sampled_from(["move", "flow"]), use_end=st.booleans())
def test_viterbi_equals_brute_force(seed: int, kind: str, use_end: bool) -> None:
    hmm, obs, pi = random_problem(seed, kind)
    rng = np.random.default_rng(seed)
    end = -rng.exponential(2.0, hmm.n) if use_end else None
    start_record = int(rng.integers(0, len(hmm.chain.P)))
    paths, lp = brute_force(hmm, obs, pi / pi.sum(), end, start_record)
    res = viterbi(hmm, obs, pi, end_log=end, start_record=start_record)
    assert res.path.shape == (obs.size + 1,) and res.path.dtype == np.int64
    assert res.log_probability == pytest.approx(lp.max(), abs=1e-9)
    # the returned path really has the returned probability (ties may pick another argmax)
    own = path_log_probability(hmm, obs, pi, res.path, end_log=end, start_record=start_record)
    assert own == pytest.approx(res.log_probability, abs=1e-12)


@SETTINGS
@given(seed=st.integers(0, 10_000), kind=st.sampled_from(["move", "flow"]), use_end=st.booleans())
def test_forward_backward_equals_brute_force(seed: int, kind: str, use_end: bool) -> None:
    hmm, obs, pi = random_problem(seed, kind)
    rng = np.random.default_rng(seed)
    end = -rng.exponential(2.0, hmm.n) if use_end else None
    start_record = int(rng.integers(0, len(hmm.chain.P)))
    paths, lp = brute_force(hmm, obs, pi / pi.sum(), end, start_record)
    w = np.exp(lp)
    total = w.sum()
    post = forward_backward(
        hmm, obs, pi, end_log=end, start_record=start_record, marginals=True, path=paths[int(np.argmax(lp))]
    )
    assert post.log_likelihood == pytest.approx(np.log(total), abs=1e-9)
    assert post.marginals is not None and post.marginals.shape == (obs.size + 1, hmm.n)
    for t in range(obs.size + 1):
        exact = np.bincount(paths[:, t], weights=w, minlength=hmm.n) / total
        np.testing.assert_allclose(post.marginals[t], exact, atol=1e-6)
    np.testing.assert_allclose(post.marginals.sum(axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(post.final, np.bincount(paths[:, -1], weights=w, minlength=hmm.n) / total, atol=1e-12)
    assert post.path_prob is not None
    best = paths[int(np.argmax(lp))]
    np.testing.assert_allclose(post.path_prob, post.marginals[np.arange(obs.size + 1), best], atol=1e-6)


def test_checkpointed_forward_backward_on_a_longer_log() -> None:
    """T = 30 spans several checkpoint blocks (K = 6); compare with a dense reference."""
    chain = random_chain(7, 2, 3, n_records=2, density=0.5)
    hmm = CompassHMM(chain)
    rng = np.random.default_rng(3)
    T = 30
    obs = rng.integers(0, 9, T).astype(np.int8)
    pi = np.full(chain.n, 1.0 / chain.n)
    end = -rng.exponential(1.0, chain.n)
    # dense reference forward-backward without scaling tricks (small T keeps it finite)
    recs = [min(t, 1) for t in range(T)]
    Ms = []
    for t in range(T):
        P = chain.P[int(recs[t])].toarray()
        a, b = np.meshgrid(np.arange(chain.n), np.arange(chain.n), indexing="ij")
        sym = hmm.emission.edge_symbols(chain, int(recs[t]), a.ravel(), b.ravel()).reshape(a.shape)
        Ms.append(P * hmm.Q[sym, obs[t]])
    alpha = [pi]
    for M in Ms:
        alpha.append(alpha[-1] @ M)
    beta = [np.exp(end)]
    for M in reversed(Ms):
        beta.insert(0, M @ beta[0])
    total = float(alpha[-1] @ beta[-1])
    post = forward_backward(hmm, obs, pi, end_log=end, marginals=True)
    assert post.log_likelihood == pytest.approx(np.log(total), rel=1e-10)
    for t in range(T + 1):
        np.testing.assert_allclose(post.marginals[t], alpha[t] * beta[t] / total, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# hmmlearn
# ---------------------------------------------------------------------------------------------


def hmmlearn_model(hmm: CompassHMM, pi: np.ndarray) -> Any:
    """hmmlearn CategoricalHMM of the state-emission ("flow") model. Our last state emits
    nothing, theirs emits the last of T + 1 symbols: symbol 9, with probability 1/2 from every
    state, all other emission probabilities halved; their log-probabilities are ours plus
    (T + 1) log(1/2)."""
    from hmmlearn.hmm import CategoricalHMM

    n = hmm.n
    sym = hmm.emission.state_symbols(hmm.chain, 0)
    B = np.zeros((n, 10))
    B[:, :9] = 0.5 * hmm.Q[sym]
    B[:, 9] = 0.5
    model = CategoricalHMM(n_components=n, n_features=10, init_params="", params="")
    model.startprob_ = pi / pi.sum()
    model.transmat_ = hmm.chain.P[0].toarray()
    model.emissionprob_ = B
    return model


@settings(max_examples=25, deadline=None)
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


# ---------------------------------------------------------------------------------------------
# impossible logs, back-pointer width, time-varying chains
# ---------------------------------------------------------------------------------------------

PERFECT = Emission(q=1.0, p_idle=0.0, floor=0.0, q_idle=1.0)


def eastward_line(n: int = 6) -> Chain:
    """1 x n cells, each moves one cell east (the last one stays)."""
    P = np.zeros((n, n))
    P[np.arange(n - 1), np.arange(1, n)] = 1.0
    P[n - 1, n - 1] = 1.0
    return make_chain(regular_grid(1, n), [P])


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


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=40), st.floats(0.05, 1.0))
def test_credible_region_is_the_smallest_set(values: list[float], level: float) -> None:
    g = np.array(values)
    if g.sum() <= 0:
        return
    g = g / g.sum()
    reg = credible_region(g, level)
    mass = g[reg].sum()
    assert mass >= level * (1 - 1e-9)
    top = np.sort(g)[::-1]
    # no smaller set reaches the level: the k-1 largest values do not
    assert top[: reg.size - 1].sum() < level * (1 - 1e-12) + 1e-15 or reg.size == 1
    assert np.all(g[reg] > 0)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    level=st.floats(0.05, 1.0),
    shape=st.sampled_from(["exp", "lognormal", "sparse", "peaked", "flat", "ties", "few"]),
    n=st.sampled_from([5, 40, 2_000, 30_000]),
)
def test_credible_summary_equals_sorting(seed: int, level: float, shape: str, n: int) -> None:
    """The cut-and-sort summary gives the size of the fully sorted region, always."""
    from driftloc.hmm import credible_summary

    rng = np.random.default_rng(seed)
    g = {
        "exp": rng.exponential(1.0, n),
        "lognormal": rng.lognormal(0.0, 6.0, n),
        "sparse": rng.random(n) * (rng.random(n) < 0.5),
        "peaked": np.exp(-rng.random(n) * 200.0),
        "flat": np.ones(n),
        "ties": rng.integers(1, 4, n).astype(float) * (rng.random(n) < 0.7),
        "few": np.where(rng.random(n) < 0.02, rng.random(n), 1e-30 * rng.random(n)),
    }[shape]
    if g.sum() <= 0:
        g[0] = 1.0
    g = g / g.sum()
    area = rng.uniform(1.0, 20.0, n)
    reg = credible_region(g, level)
    count, a = credible_summary(g, level, area)
    order = np.argsort(-g, kind="stable")
    cs = np.cumsum(g[order])
    # smallest set up to rounding: near level 1 the count of negligible cells is ill-posed
    assert cs[count - 1] >= level * (1 - 1e-9)
    assert count == 1 or cs[count - 2] <= level * (1 + 1e-9)
    assert a == pytest.approx(area[order[:count]].sum(), rel=1e-9)
    assert count == reg.size


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    level=st.sampled_from([0.05, 0.5, 0.9, 0.99, 1.0]),
    shape=st.sampled_from(["exp", "peaked", "ties", "few", "flat", "plateau"]),
    n=st.sampled_from([3, 33, 40, 300]),
    scaled=st.booleans(),
)
def test_summarise_equals_sorting_in_a_window(seed: int, level: float, shape: str, n: int, scaled: bool) -> None:
    """The per-step summaries of a window of a row (picking the largest values one by one, or
    sorting when they do not reach the level) are those of sorting it: the MAP cell (lowest id
    among ties) and its value, the size of :func:`credible_region`, the area summed in that
    order (the same bits), and the row divided by the scale (the same bits)."""
    from driftloc.hmm import _summarise

    rng = np.random.default_rng(seed)
    g = {
        "exp": rng.exponential(1.0, n),
        "peaked": np.exp(-rng.random(n) * 200.0),
        "ties": rng.integers(1, 4, n).astype(float) * (rng.random(n) < 0.7),
        "few": np.where(rng.random(n) < 0.05, rng.random(n), 1e-30 * rng.random(n)),
        "flat": np.ones(n),
        "plateau": np.where(rng.random(n) < 0.2, 1.0, rng.random(n) * 1e-3),
    }[shape]
    lo = int(rng.integers(0, max(1, n // 4)))
    hi = int(rng.integers(lo + 1, n + 1))
    scale = float(rng.uniform(0.5, 3.0)) * g[lo:hi].sum() if scaled else 1.0
    if not scaled and g[lo:hi].sum() > 0:
        g = g / g[lo:hi].sum()
    area = rng.uniform(1.0, 20.0, n)
    row = g.copy()
    out = (np.zeros(1, np.int64), np.zeros(1), np.zeros(1, np.int64), np.zeros(1))
    top, pos = np.empty(n), np.empty(n, np.int64)
    _summarise(0, row, lo, hi, scale, area, level, *out, top, pos)
    want = g[lo:hi] / scale if scaled else g[lo:hi]
    np.testing.assert_array_equal(row[lo:hi], want)
    if not np.any(want > 0):
        assert (out[0][0], out[1][0], out[2][0], out[3][0]) == (0, 0.0, 0, 0.0)
        return
    assert out[0][0] == lo + int(np.argmax(want)) and out[1][0] == want.max()
    reg = credible_region(want, level)
    assert out[2][0] == reg.size
    a = 0.0
    for c in reg:  # decreasing value, lowest cell first among ties
        a += area[lo + c]
    assert out[3][0] == a


# ---------------------------------------------------------------------------------------------
# the real sample
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def wcofs() -> tuple[Chain, Groups, CompassHMM]:
    layer = read_layer("driftloc/data/WCOFS_subset.nc")
    chain = build_chain(layer, dt=43200, r=0.8)
    return chain, analyze(chain.P[0]), CompassHMM(chain)


def simulate(chain: Chain, start: int, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A path drawn from the chain and its perfect compass readings."""
    rng = np.random.default_rng(seed)
    P = chain.P[0]
    x = [start]
    for _ in range(steps):
        row = P[x[-1]]
        x.append(int(rng.choice(row.indices, p=row.data)))
    path = np.array(x)
    from driftloc.compass import move_direction

    return path, move_direction(chain.grid, path[:-1], path[1:])


def make_log(
    chain: Chain, path: np.ndarray, obs: np.ndarray, end: bool = True, interval: float | None = None
) -> CompassLog:
    g = chain.grid
    d: dict[str, Any] = {
        "log_id": "test-log",
        "depth_m": 0,
        "start_time": "2024-10-17T01:00:00Z",
        "interval_s": chain.dt if interval is None else interval,
        "start": {"lat": float(g.lat[path[0]]), "lon": float(g.lon[path[0]])},
        "compass": [SYMBOLS[o] for o in obs],
    }
    if end:
        d["end"] = {"lat": float(g.lat[path[-1]]), "lon": float(g.lon[path[-1]])}
    return CompassLog.model_validate(d)


def test_start_distributions(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, _, _ = wcofs
    g = chain.grid
    c = 900
    lon, lat = float(g.lon[c]), float(g.lat[c])
    det = start_distribution(g, lon, lat)
    assert det[c] == 1.0 and det.sum() == 1.0
    ring = start_distribution(g, lon, lat, "neighbourhood")
    np.testing.assert_array_equal(np.flatnonzero(ring), g.ring(c, 1))
    np.testing.assert_allclose(ring[ring > 0], 1.0 / np.count_nonzero(ring))
    ring2 = start_distribution(g, lon, lat, "neighbourhood", ring=2)
    assert np.count_nonzero(ring2) > np.count_nonzero(ring)
    rad = start_distribution(g, lon, lat, "neighbourhood", radius_km=10.0)
    d = np.hypot(g.x - g.x[c], g.y - g.y[c])
    np.testing.assert_array_equal(np.flatnonzero(rad), np.flatnonzero(d <= 10_000.0))
    uni = start_distribution(g, lon, lat, "uniform")
    np.testing.assert_allclose(uni, 1.0 / g.n)
    with pytest.raises(ValueError, match="unknown start mode"):
        start_distribution(g, lon, lat, "psychic")


@pytest.mark.parametrize(("lat", "lon"), [(45.0, -123.3), (30.0, -140.0)])
def test_start_on_land_or_off_grid_is_rejected(wcofs: tuple[Chain, Groups, CompassHMM], lat: float, lon: float) -> None:
    chain, _, hmm = wcofs
    with pytest.raises(LogError, match="on land or outside the model grid"):
        start_distribution(chain.grid, lon, lat)
    log = CompassLog.model_validate(
        {
            "log_id": "x",
            "depth_m": 0,
            "start_time": "2024-10-17T01:00:00Z",
            "interval_s": chain.dt,
            "start": {"lat": lat, "lon": lon},
            "compass": "N N",
        }
    )
    with pytest.raises(LogError, match="start fix"):
        localize(hmm, log)


def test_end_weights(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, _, _ = wcofs
    g = chain.grid
    c = 900
    soft = end_log_weights(g, float(g.lon[c]), float(g.lat[c]), "soft", sigma_km=5.0)
    assert soft[c] == pytest.approx(0.0, abs=1e-6) and np.all(soft <= 0)
    d = np.hypot(g.x - g.x[c], g.y - g.y[c])
    np.testing.assert_allclose(soft, -0.5 * (d / 5000.0) ** 2, atol=1e-6)
    hard = end_log_weights(g, float(g.lon[c]), float(g.lat[c]), "hard", radius_km=8.0)
    np.testing.assert_array_equal(np.isfinite(hard), d <= 8000.0)
    with pytest.raises(LogError, match="end fix"):
        end_log_weights(g, -140.0, 30.0)


def test_localize_track(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, groups, hmm = wcofs
    path, obs = simulate(chain, 900, 30, seed=1)
    log = make_log(chain, path, obs)
    tr = localize(hmm, log, groups=groups)
    T = obs.size
    assert tr.n_points == T + 1
    assert tr.times.dtype == np.dtype("datetime64[s]")
    assert tr.times[0] == np.datetime64("2024-10-17T01:00:00")
    assert tr.times[-1] - tr.times[0] == np.timedelta64(int(T * chain.dt), "s")
    assert tr.cells[0] == 900  # deterministic start
    np.testing.assert_array_equal(tr.lon, chain.grid.lon[tr.cells])
    np.testing.assert_array_equal(tr.lat, chain.grid.lat[tr.cells])
    assert np.all((tr.posterior > 0) & (tr.posterior <= 1 + 1e-9))
    assert tr.posterior[0] == pytest.approx(1.0)
    area = chain.grid.area_m2 / 1e6
    assert tr.credible_area_km2[0] == pytest.approx(area[900])
    assert np.all(tr.credible_area_km2 >= area.min() - 1e-9)
    assert np.all(tr.credible_cells >= 1)
    # the track's log-probability is the joint probability of its cells (with the soft end term)
    end = end_log_weights(chain.grid, log.end.lon, log.end.lat, "soft")  # type: ignore[union-attr]
    assert tr.log_probability == pytest.approx(
        path_log_probability(hmm, obs, np.eye(chain.n)[900], tr.cells, end_log=end), abs=1e-9
    )
    assert tr.log_likelihood >= tr.log_probability
    # regions and attractor probabilities
    assert tr.regions is not None and len(tr.regions) == T + 1
    assert tr.regions[5] == groups.label_of(int(tr.cells[5]))
    assert tr.final_region == groups.label_of(int(tr.cells[-1]))
    assert tr.absorption is not None and tr.absorption.shape == (groups.n_attractors,)
    assert tr.absorption.sum() == pytest.approx(1.0)
    assert tr.attractor_labels == tuple(f"B_{i + 1}" for i in range(groups.n_attractors))


def test_geojson(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, groups, hmm = wcofs
    path, obs = simulate(chain, 700, 12, seed=2)
    tr = localize(hmm, make_log(chain, path, obs), groups=groups)
    f = tr.to_geojson()
    text = json.dumps(f, allow_nan=False)  # strict JSON
    assert json.loads(text) == f
    assert f["type"] == "Feature" and f["geometry"]["type"] == "LineString"
    coords = f["geometry"]["coordinates"]
    assert len(coords) == tr.n_points
    assert coords[3] == [float(tr.lon[3]), float(tr.lat[3])]
    p = f["properties"]
    assert p["log_id"] == "test-log"
    assert p["datetimes"][0] == "2024-10-17T01:00:00Z"
    assert p["datetimes"][1] == "2024-10-17T13:00:00Z"
    for key in ("cells", "posterior", "credible_area_km2", "regions", "datetimes"):
        assert len(p[key]) == tr.n_points, key
    assert p["final_region"] == tr.final_region
    assert p["absorption"] == pytest.approx(list(tr.absorption))  # type: ignore[arg-type]
    assert p["log_probability"] == tr.log_probability
    # without groups the region fields are null
    plain = localize(hmm, make_log(chain, path, obs)).to_geojson()["properties"]
    assert plain["regions"] is None and plain["absorption"] is None


def test_hard_end_is_honoured(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, _, hmm = wcofs
    g = chain.grid
    path, obs = simulate(chain, 1000, 25, seed=4)
    log = make_log(chain, path, obs)
    assert log.end is not None
    ex, ey = g.projection.forward(log.end.lon, log.end.lat)
    for radius in (2.0, 6.0, 15.0):
        tr = localize(hmm, log, end="hard", end_radius_km=radius)
        last = int(tr.cells[-1])
        assert np.hypot(g.x[last] - ex, g.y[last] - ey) <= radius * 1000.0 + 1e-6
    # a sharp soft fix also ends next to the true end, which is reachable
    tr = localize(hmm, log, end="soft", end_sigma_km=0.3)
    assert tr.cells[-1] == path[-1]
    free = localize(hmm, log, end="ignore")
    assert free.log_probability >= tr.log_probability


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


def test_flow_emission_on_the_sample_equals_hmmlearn(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, _, _ = wcofs
    hmm = CompassHMM(chain, Emission(kind="flow"))
    path, obs = simulate(chain, 800, 15, seed=6)
    pi = np.eye(chain.n)[800]
    model = hmmlearn_model(hmm, pi)
    their_lp, _ = model.decode(np.append(obs, 9).reshape(-1, 1), algorithm="viterbi")
    ours = viterbi(hmm, obs, pi)
    assert ours.log_probability + 16 * np.log(0.5) == pytest.approx(their_lp, abs=1e-8)


def test_localize_options(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, _, hmm = wcofs
    path, obs = simulate(chain, 900, 10, seed=7)
    log = make_log(chain, path, obs, end=False)
    uni = localize(hmm, log, start="uniform")
    # the start is unknown: even after 10 readings the first position is spread over many cells
    assert uni.credible_area_km2[0] > 10 * chain.grid.area_m2.max() / 1e6
    ring = localize(hmm, log, start="neighbourhood", radius_km=8.0)
    assert ring.n_points == 11
    vec = np.zeros(chain.n)
    vec[[899, 900]] = [0.25, 0.75]
    assert localize(hmm, log, start=vec).cells[0] in (899, 900)
    with pytest.raises(LogError, match="43200 s step"):
        localize(hmm, make_log(chain, path, obs, interval=3600.0))
    with pytest.raises(ValueError, match="end mode"):
        localize(hmm, make_log(chain, path, obs), end="maybe")
    flow = localize(chain, log, emission=Emission(kind="flow"))
    assert flow.n_points == 11


def test_localize_time_varying_sample() -> None:
    layer = read_layer("driftloc/data/WCOFS_subset.nc")
    chain = build_chain(layer, dt=3600, r=0.8, time_varying=True)
    assert chain.time_varying and len(chain.P) == 4
    path, obs = simulate(chain, 900, 6, seed=8)
    log = make_log(chain, path, obs)
    tr = localize(chain, log)
    # the log starts at the first record; a log starting two hours later starts at record 2
    later = log.model_copy(update={"start_time": log.start_time + timedelta(hours=2)})
    tr2 = localize(chain, later)
    hmm = CompassHMM(chain)
    end = end_log_weights(chain.grid, log.end.lon, log.end.lat, "soft")  # type: ignore[union-attr]
    pi = np.eye(chain.n)[900]
    for track, rec in ((tr, 0), (tr2, 2)):
        assert track.log_probability == pytest.approx(
            path_log_probability(hmm, obs, pi, track.cells, end_log=end, start_record=rec), abs=1e-9
        )


# ---------------------------------------------------------------------------------------------
# fused passes (localize's single-thread path) against the checkpointed kernels and viterbi()
# ---------------------------------------------------------------------------------------------


def tiny_log(chain: Chain, obs: np.ndarray, start_cell: int = 0, end_cell: int | None = None) -> CompassLog:
    g = chain.grid
    d: dict[str, Any] = {
        "log_id": "tiny",
        "depth_m": 0,
        "start_time": "2024-01-01T00:00:00Z",
        "interval_s": chain.dt,
        "compass": [SYMBOLS[o] for o in obs],
        "start": {"lat": float(g.lat[start_cell]), "lon": float(g.lon[start_cell])},
    }
    if end_cell is not None:
        d["end"] = {"lat": float(g.lat[end_cell]), "lon": float(g.lon[end_cell])}
    return CompassLog.model_validate(d)


def assert_same_posterior(a: Any, b: Any) -> None:
    assert a.log_likelihood == pytest.approx(b.log_likelihood, rel=1e-12, abs=1e-12)
    np.testing.assert_array_equal(a.credible_cells, b.credible_cells)
    np.testing.assert_array_equal(a.map_cells, b.map_cells)
    np.testing.assert_allclose(a.credible_area_km2, b.credible_area_km2, rtol=1e-12)
    np.testing.assert_allclose(a.map_prob, b.map_prob, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(a.final, b.final, rtol=1e-12, atol=1e-300)
    if a.path_prob is not None or b.path_prob is not None:
        np.testing.assert_allclose(a.path_prob, b.path_prob, rtol=1e-12, atol=1e-300)
    if a.marginals is not None:
        np.testing.assert_allclose(a.marginals, b.marginals, rtol=1e-6, atol=1e-30)


@SETTINGS
@given(seed=st.integers(0, 10_000), kind=st.sampled_from(["move", "flow"]), use_end=st.booleans(), ties=st.booleans())
@example(seed=5514, kind="move", use_end=False, ties=True)  # a start vector that normalises to other bits twice
def test_fused_localize_equals_viterbi_and_checkpointed(seed: int, kind: str, use_end: bool, ties: bool) -> None:
    """localize's fused path: the Viterbi path of viterbi() bit for bit (the restricted
    recursion is exact), the posterior of the checkpointed kernels, on random chains; with
    ``ties`` every path of the same transitions is equally likely (uniform readings and rows)."""
    rng = np.random.default_rng(seed)
    ny, nx = [(1, 3), (2, 2), (2, 3), (3, 3), (3, 4)][seed % 5]
    chain = random_chain(seed, ny, nx, n_records=1 + seed % 3, density=float(rng.uniform(0.2, 0.9)))
    if ties:
        mats = [np.where(P.toarray() > 0, 1.0, 0.0) for P in chain.P]
        chain = make_chain(chain.grid, [m / m.sum(axis=1, keepdims=True) for m in mats], chain.u, chain.v)
        emission = Emission(kind=kind, q=1 / 9, p_idle=1 / 9, floor=1 / 9, q_idle=1 / 9)
    else:
        emission = Emission(kind=kind, q=float(rng.uniform(0.3, 0.95)))
    hmm = CompassHMM(chain, emission)
    T = int(rng.integers(1, 30))
    obs = rng.integers(0, 9, T).astype(np.int8)
    pi = rng.random(chain.n) * (rng.random(chain.n) < 0.6)
    pi[rng.integers(0, chain.n)] += 0.1
    end = -rng.exponential(2.0, chain.n) if use_end else None
    if use_end and rng.random() < 0.3:
        end[rng.random(chain.n) < 0.5] = -np.inf
    rec = int(rng.integers(0, len(chain.P)))
    log = tiny_log(chain, obs)
    kw: dict[str, Any] = dict(start=pi, start_record=rec)
    from driftloc.hmm import _check_start

    try:  # localize normalises a start vector, then decodes with it (viterbi() normalises again)
        ref = viterbi(hmm, obs, _check_start(pi, chain.n), end_log=end, start_record=rec)
    except ImpossibleLogError as exc:
        with pytest.raises(ImpossibleLogError) as info:
            _localize_with_end(hmm, log, end, kw, "fused")
        assert info.value.step == exc.step and str(info.value) == str(exc)
        return
    fused = _localize_with_end(hmm, log, end, kw, "fused")
    plain = _localize_with_end(hmm, log, end, kw, "checkpointed")
    np.testing.assert_array_equal(fused.cells, ref.path)
    assert fused.log_probability == ref.log_probability
    np.testing.assert_array_equal(plain.cells, ref.path)
    np.testing.assert_array_equal(fused.credible_cells, plain.credible_cells)
    np.testing.assert_allclose(fused.posterior, plain.posterior, rtol=1e-12, atol=1e-300)
    assert fused.log_likelihood == pytest.approx(plain.log_likelihood, rel=1e-12, abs=1e-12)
    a = forward_backward(hmm, obs, pi, end_log=end, start_record=rec, path=ref.path, marginals=True, method="fused")
    b = forward_backward(
        hmm, obs, pi, end_log=end, start_record=rec, path=ref.path, marginals=True, method="checkpointed"
    )
    assert_same_posterior(a, b)


def _localize_with_end(
    hmm: CompassHMM, log: CompassLog, end: np.ndarray | None, kw: dict[str, Any], method: str
) -> Any:
    """localize() with an arbitrary end log-weight vector (patched in for the end fix)."""
    import driftloc.hmm as H

    if end is None:
        return localize(hmm, log, method=method, **kw)
    real = H.end_log_weights
    try:
        H.end_log_weights = lambda *a, **k: end  # type: ignore[assignment]
        with_end = log.model_copy(update={"end": log.start})
        return localize(hmm, with_end, method=method, **kw)
    finally:
        H.end_log_weights = real


def test_fused_localize_on_the_sample(wcofs: tuple[Chain, Groups, CompassHMM], monkeypatch: pytest.MonkeyPatch) -> None:
    """Starts, end fixes, wrong readings and log lengths on the real model: the fused track is
    the checkpointed one (cells, log-probability, credible sizes exactly, floats to 1e-12), and
    the restricted Viterbi did run restricted."""
    import driftloc.hmm as H

    chain, groups, hmm = wcofs
    thetas: list[float] = []
    real = H._restricted_viterbi

    def spy(*args: Any) -> Any:
        thetas.append(float(args[12]))
        return real(*args)

    monkeypatch.setattr(H, "_restricted_viterbi", spy)
    rng = np.random.default_rng(21)
    for k in range(12):
        start = int(rng.integers(chain.n))
        path, obs = simulate(chain, start, [1, 3, 40, 100][k % 4], seed=100 + k)
        obs = obs.copy()
        if k % 3 == 1:
            obs[rng.random(obs.size) < 0.15] = rng.integers(0, 9)
        log = make_log(chain, path, obs, end=k % 2 == 0)
        kw: dict[str, Any] = [
            {},
            {"start": "neighbourhood", "ring": 2},
            {"start": "uniform"},
            {"end": "hard", "end_radius_km": 12.0},
        ][k % 4]
        try:
            plain = localize(hmm, log, groups=groups, method="checkpointed", **kw)
        except ImpossibleLogError as exc:
            with pytest.raises(ImpossibleLogError) as info:
                localize(hmm, log, groups=groups, method="fused", **kw)
            assert info.value.step == exc.step
            continue
        fused = localize(hmm, log, groups=groups, **kw)  # auto: fused on this model
        np.testing.assert_array_equal(fused.cells, plain.cells)
        assert fused.log_probability == plain.log_probability
        np.testing.assert_array_equal(fused.credible_cells, plain.credible_cells)
        np.testing.assert_allclose(fused.credible_area_km2, plain.credible_area_km2, rtol=1e-12)
        np.testing.assert_allclose(fused.posterior, plain.posterior, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(fused.absorption, plain.absorption, rtol=1e-10, atol=1e-15)
        assert fused.log_likelihood == pytest.approx(plain.log_likelihood, rel=1e-12)
        assert fused.regions == plain.regions
    assert any(t > 0 for t in thetas)


def test_fused_forward_windows_are_the_successor_hull(
    wcofs: tuple[Chain, Groups, CompassHMM], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each forward step's window is exactly [lowest, highest + 1) of the successors of the cells
    holding mass (the search stops within halo ids of the ends), on the sample and random chains."""
    import driftloc.hmm as H

    seen: list[tuple[Any, ...]] = []
    real = H._push_forward

    def spy(*args: Any) -> Any:
        res = real(*args)
        seen.append(args[:4] + (args[10].copy(), args[11].copy()))  # before the backward pass
        return res

    monkeypatch.setattr(H, "_push_forward", spy)
    chain, _, hmm = wcofs
    cases = []
    for k, ring in enumerate([0, 1, 3]):
        path, obs = simulate(chain, [700, 20, 1500][k], 25, seed=40 + k)
        g = chain.grid
        pi = start_distribution(g, float(g.lon[path[0]]), float(g.lat[path[0]]), "neighbourhood", ring=ring)
        cases.append((hmm, obs, pi))
    for seed in range(6):
        small = random_chain(seed, 3, 4, n_records=2, density=0.3)
        rng = np.random.default_rng(seed)
        cases.append((CompassHMM(small), rng.integers(0, 9, 12).astype(np.int8), np.eye(small.n)[seed % small.n]))
    for model, obs, pi in cases:
        seen.clear()
        try:
            forward_backward(model, obs, pi, method="fused", start_record=0)
        except ImpossibleLogError:
            continue
        _, blk, ptr, code, alphas, win = seen[0]
        n = alphas.shape[1]
        for t in range(obs.size):
            live = np.flatnonzero(alphas[t, win[t, 0] : win[t, 1]] > 0) + win[t, 0]
            succ = np.concatenate(
                [code[ptr[blk[t], i] : ptr[blk[t], i + 1]] & np.uint32(H.CELL_MASK) for i in live] + [np.zeros(0)]
            )
            lo, hi = (int(succ.min()), int(succ.max()) + 1) if succ.size else (n, n)
            assert (win[t + 1, 0], win[t + 1, 1]) == (lo, hi)


def test_fused_impossible_logs_raise_like_viterbi() -> None:
    hmm = CompassHMM(eastward_line(), PERFECT)
    chain = hmm.chain
    for obs, step in (([2, 2, 6, 2], 2), ([2, 8], 1), ([6], 0)):
        o = np.array(obs, dtype=np.int8)
        with pytest.raises(ImpossibleLogError) as ref:
            viterbi(hmm, o, np.eye(6)[0])
        with pytest.raises(ImpossibleLogError) as got:
            localize(hmm, tiny_log(chain, o), end="ignore")
        assert got.value.step == ref.value.step == step and str(got.value) == str(ref.value)
    # the end fix: cell 5 is three steps away
    with pytest.raises(ImpossibleLogError, match="end fix") as info:
        localize(hmm, tiny_log(chain, np.array([2, 2], dtype=np.int8), end_cell=5), end="hard", end_radius_km=0.1)
    assert info.value.step == 1


def test_fused_workspaces_across_shapes_and_threads(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    """Per-thread buffers are reused across calls of different lengths and models and by
    several threads at once (the kernels release the GIL): every track equals the one computed
    alone."""
    from concurrent.futures import ThreadPoolExecutor

    chain, groups, hmm = wcofs
    small = CompassHMM(random_chain(3, 2, 3))
    jobs = []
    for k in range(16):
        path, obs = simulate(
            chain, int(np.random.default_rng(k).integers(chain.n)), [5, 60, 100, 60][k % 4], seed=200 + k
        )
        jobs.append(make_log(chain, path, obs, end=k % 2 == 1))
    ref = [localize(hmm, log, groups=groups, method="checkpointed") for log in jobs]
    tiny_obs = np.array([2, 0, 4, 6, 8], dtype=np.int8)
    tiny_ref = localize(small, tiny_log(small.chain, tiny_obs), end="ignore", method="checkpointed")

    def run(k: int) -> Any:
        if k % 5 == 4:  # another model and length in between
            tr = localize(small, tiny_log(small.chain, tiny_obs), end="ignore")
            np.testing.assert_array_equal(tr.cells, tiny_ref.cells)
        return localize(hmm, jobs[k % len(jobs)], groups=groups)

    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(run, range(48)))
    for k, tr in enumerate(got):
        r = ref[k % len(jobs)]
        np.testing.assert_array_equal(tr.cells, r.cells)
        np.testing.assert_array_equal(tr.credible_cells, r.credible_cells)
        np.testing.assert_allclose(tr.posterior, r.posterior, rtol=1e-12, atol=1e-300)


def test_fused_limit_and_weight_tables_fall_back(
    wcofs: tuple[Chain, Groups, CompassHMM], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Above FUSED_MAX_ENTRIES "auto" takes the checkpointed kernels; without weight tables
    the fused kernels form the products themselves: the same answers either way."""
    import driftloc.hmm as H

    chain, _, hmm = wcofs
    path, obs = simulate(chain, 700, 30, seed=31)
    pi = start_distribution(chain.grid, float(chain.grid.lon[700]), float(chain.grid.lat[700]), "neighbourhood", ring=1)
    ref = forward_backward(hmm, obs, pi, path=path, marginals=True, method="fused")
    monkeypatch.setattr(H, "FUSED_MAX_ENTRIES", 10)
    assert_same_posterior(forward_backward(hmm, obs, pi, path=path, marginals=True), ref)
    monkeypatch.setattr(H, "WEIGHT_TABLE_MAX_BYTES", 0)
    bare = CompassHMM(chain)
    assert bare.successors(0).w.shape[1] == 0
    assert_same_posterior(forward_backward(bare, obs, pi, path=path, marginals=True, method="fused"), ref)
    log = make_log(chain, path, obs)
    np.testing.assert_array_equal(
        localize(bare, log, method="fused").cells, localize(hmm, log, method="checkpointed").cells
    )
    with pytest.raises(ValueError, match="method"):
        forward_backward(hmm, obs, pi, method="fast")


def test_weight_table_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    """Tables stop at the per-model budget; records without them (and logs mixing records with
    and without) give the same answers as with them."""
    import driftloc.hmm as H

    chain = random_chain(5, 3, 3, n_records=3, density=0.5)
    rng = np.random.default_rng(5)
    obs = rng.integers(0, 9, 12).astype(np.int8)
    pi = rng.random(chain.n)
    full = CompassHMM(chain)
    refs = [forward_backward(full, obs, pi, start_record=r, marginals=True, method="fused") for r in range(3)]
    one = 9 * 8 * full.successors(0).p.size  # one table of record 0
    monkeypatch.setattr(H, "WEIGHT_TABLES_TOTAL_BYTES", one)
    thin = CompassHMM(chain)
    for r in range(3):
        assert_same_posterior(forward_backward(thin, obs, pi, start_record=r, marginals=True, method="fused"), refs[r])
    tables = [thin.successors(r).w.shape[1] > 0 for r in range(3)] + [
        thin.pull_weights(r).shape[1] > 0 for r in range(3)
    ]
    assert sum(tables) == 1


def test_fused_plan_is_kept_per_record_only_for_single_record_logs() -> None:
    """The stacked structures of a one-record log are built once per record (views of the
    record's own arrays); those of a log spanning records are fresh stacks, never kept."""
    import driftloc.hmm as H

    chain = random_chain(7, 3, 3, n_records=3, density=0.5)
    hmm = CompassHMM(chain)
    one = hmm.fused_plan([1])
    assert hmm.fused_plan([1]) is one and one.code is hmm.successors(1).code
    assert one.logp_d is hmm.predecessors(1).logp and one.w_d is hmm.pull_weights(1)
    assert one.halo == hmm.links(1, "src").halo
    assert one.weight == hmm.successors(1).p_min * float(hmm.Q.min())
    two = hmm.fused_plan([0, 2])
    assert hmm.fused_plan([0, 2]) is not two and list(hmm._plans) == [1]
    ptr, (code,) = H._stack([hmm.successors(0), hmm.successors(2)], ("code",))
    np.testing.assert_array_equal(two.ptr, ptr)
    np.testing.assert_array_equal(two.code, code)
    np.testing.assert_array_equal(two.logp_error, [hmm.successors(r).logp_error for r in (0, 2)])


def test_path_marginals_read_inside_the_windows_only() -> None:
    """The marginal of a path's cell is read from its row inside the row's window, 0 outside
    (where a reused buffer holds stale values); cell areas are computed once per grid."""
    import driftloc.hmm as H

    rng = np.random.default_rng(3)
    gam = rng.random((6, 10))
    win = np.array([[0, 10], [2, 5], [3, 4], [0, 0], [9, 10], [4, 8]], dtype=np.int64)
    path = np.array([7, 4, 5, 0, 9, 3], dtype=np.int64)
    expect = [gam[t, j] if win[t, 0] <= j < win[t, 1] else 0.0 for t, j in enumerate(path)]
    np.testing.assert_array_equal(H._path_marginals(gam, win, path), expect)
    grid = regular_grid(2, 3)
    assert H._area_km2(grid) is H._area_km2(grid)
    np.testing.assert_array_equal(H._area_km2(grid), grid.area_m2 / 1e6)
