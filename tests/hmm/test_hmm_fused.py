"""The forward-backward sweeps (kernels/forward_backward.py) in their two layouts: fused
(localize's path on the service's models: all forward vectors kept, the Viterbi restricted by the
posterior) against viterbi() and the reference decoder, and checkpointed (bounded memory) against
fused, bit for bit; their windows, per-thread buffers, weight tables and per-record plans."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from driftloc.analysis import Groups
from driftloc.cellmap import Chain
from driftloc.errors import ImpossibleLogError
from driftloc.hmm import (
    CELL_MASK,
    CompassHMM,
    Emission,
    LocalizeOptions,
    forward_backward,
    localization,
    localize,
    posterior,
    restricted,
    start_distribution,
    structures,
    viterbi,
)
from driftloc.hmm.credible import cell_areas_km2
from driftloc.hmm.inputs import check_start
from driftloc.hmm.kernels.forward_backward import path_marginals
from driftloc.log import CompassLog
from tests.hmm import reference
from tests.hmm.models import (
    PERFECT,
    assert_same_posterior,
    eastward_line,
    make_chain,
    make_log,
    random_chain,
    regular_grid,
    simulate,
    tiny_log,
)
from tests.support.hypothesis_profiles import examples

SETTINGS = settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(seed=st.integers(0, 10_000), kind=st.sampled_from(["move", "flow"]), use_end=st.booleans(), ties=st.booleans())
@example(seed=5514, kind="move", use_end=False, ties=True)  # a start vector that normalises to other bits twice
def test_fused_localize_equals_viterbi_and_checkpointed(seed: int, kind: str, use_end: bool, ties: bool) -> None:
    """localize's fused path: the Viterbi path of viterbi() bit for bit (the restricted
    recursion is exact), the posterior of the checkpointed layout, on random chains; with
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
    kw: dict[str, Any] = dict(start_prob=pi, start_record=rec)
    try:  # localize normalises a start vector, then decodes with it (viterbi() normalises again)
        vit = viterbi(hmm, obs, check_start(pi, chain.n), end_log=end, start_record=rec)
    except ImpossibleLogError as exc:
        with pytest.raises(ImpossibleLogError) as info:
            _localize_with_end(hmm, log, end, kw, "fused")
        assert info.value.step == exc.step and str(info.value) == str(exc)
        return
    fused = _localize_with_end(hmm, log, end, kw, "fused")
    plain = _localize_with_end(hmm, log, end, kw, "checkpointed")
    np.testing.assert_array_equal(fused.cells, vit.path)
    assert fused.log_probability == vit.log_probability
    np.testing.assert_array_equal(plain.cells, vit.path)
    best, _ = reference.viterbi(chain, emission, obs, pi, end, rec)  # the plain decoder agrees
    assert fused.log_probability == pytest.approx(best, abs=1e-6 * (T + 1))
    log_lik, _ = reference.forward_backward(chain, emission, obs, pi, end, rec)
    assert fused.log_likelihood == pytest.approx(log_lik, rel=1e-10, abs=1e-9)
    np.testing.assert_array_equal(fused.credible.n_cells, plain.credible.n_cells)
    np.testing.assert_allclose(fused.posterior, plain.posterior, rtol=1e-12, atol=1e-300)
    assert fused.log_likelihood == pytest.approx(plain.log_likelihood, rel=1e-12, abs=1e-12)
    a = forward_backward(hmm, obs, pi, end_log=end, start_record=rec, path=vit.path, marginals=True, method="fused")
    b = forward_backward(
        hmm, obs, pi, end_log=end, start_record=rec, path=vit.path, marginals=True, method="checkpointed"
    )
    assert_same_posterior(a, b)


POSTERIOR_FIELDS = ("log_likelihood", "map_cells", "map_prob", "path_prob", "credible_cells", "credible_area_km2")


def assert_identical(a: Any, b: Any) -> None:
    """Two posteriors with the same bits in every field (dense marginals included)."""
    for name in (*POSTERIOR_FIELDS, "final", "marginals"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@SETTINGS
@given(
    seed=st.integers(0, 10_000),
    T=st.integers(1, 60),
    use_end=st.booleans(),
    kind=st.sampled_from(["move", "flow"]),
)
def test_checkpointed_equals_fused_bit_for_bit(seed: int, T: int, use_end: bool, kind: str) -> None:
    """The checkpointed layout (blocks of ceil(sqrt(T + 1)) steps, odd and even, recomputed on
    the way back) gives the fused numbers exactly, on chains of one to three records."""
    rng = np.random.default_rng(seed)
    chain = random_chain(seed, 3, 4, n_records=1 + seed % 3, density=float(rng.uniform(0.15, 0.5)))
    hmm = CompassHMM(chain, Emission(kind=kind))
    obs = rng.integers(0, 9, T).astype(np.int8)
    pi = rng.random(chain.n) * (rng.random(chain.n) < 0.5)
    pi[rng.integers(0, chain.n)] += 0.1
    end = -rng.exponential(2.0, chain.n) if use_end else None
    path = rng.integers(0, chain.n, T + 1)
    kw: dict[str, Any] = dict(end_log=end, path=path, marginals=True, start_record=int(rng.integers(0, len(chain.P))))
    try:
        a = forward_backward(hmm, obs, pi, method="fused", **kw)
    except ImpossibleLogError as exc:
        with pytest.raises(ImpossibleLogError) as info:
            forward_backward(hmm, obs, pi, method="checkpointed", **kw)
        assert str(info.value) == str(exc)
        return
    assert_identical(forward_backward(hmm, obs, pi, method="checkpointed", **kw), a)


def test_checkpointed_equals_fused_on_the_sample(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    """On the real model the windows start narrow and widen: both layouts, the same bits, and the
    same track from localize."""
    chain, groups, hmm = wcofs
    g = chain.grid
    for k, steps in enumerate([1, 3, 8, 24, 100, 143]):
        path, obs = simulate(chain, 150 + 230 * k, steps, seed=60 + k)
        pi = start_distribution(g, float(g.lon[path[0]]), float(g.lat[path[0]]), "neighbourhood", ring=k % 3)
        end = -0.5 * ((g.x - g.x[path[-1]]) ** 2 + (g.y - g.y[path[-1]]) ** 2) / 4000.0**2 if k % 2 else None
        kw: dict[str, Any] = dict(end_log=end, path=path, marginals=k % 2 == 0)
        a = forward_backward(hmm, obs, pi, method="fused", **kw)
        assert_identical(forward_backward(hmm, obs, pi, method="checkpointed", **kw), a)
        log = make_log(chain, path, obs)
        fused, plain = (localize(hmm, log, LocalizeOptions(method=m), groups=groups) for m in ("fused", "checkpointed"))
        np.testing.assert_array_equal(fused.cells, plain.cells)
        assert fused.regions is not None and plain.regions is not None
        for name, a, b in (
            ("posterior", fused.posterior, plain.posterior),
            ("credible cells", fused.credible.n_cells, plain.credible.n_cells),
            ("credible area", fused.credible.area_km2, plain.credible.area_km2),
            ("absorption", fused.regions.absorption, plain.regions.absorption),
        ):
            np.testing.assert_array_equal(a, b, err_msg=name)
        assert (fused.log_probability, fused.log_likelihood) == (plain.log_probability, plain.log_likelihood)


def _localize_with_end(
    hmm: CompassHMM, log: CompassLog, end: np.ndarray | None, kw: dict[str, Any], method: str
) -> Any:
    """localize() with an arbitrary end log-weight vector (patched in for the end fix)."""
    if end is None:
        return localize(hmm, log, LocalizeOptions(method=method, end="soft"), **kw)
    real = localization.end_log_weights
    try:
        localization.end_log_weights = lambda *a, **k: end  # type: ignore[assignment]
        with_end = log.model_copy(update={"end": log.start})
        return localize(hmm, with_end, LocalizeOptions(method=method, end="soft"), **kw)
    finally:
        localization.end_log_weights = real


def test_fused_localize_on_the_sample(wcofs: tuple[Chain, Groups, CompassHMM], monkeypatch: pytest.MonkeyPatch) -> None:
    """Starts, end fixes, wrong readings and log lengths on the real model: the fused track is
    the checkpointed one (cells, log-probability, credible sizes exactly, floats to 1e-12), and
    the restricted Viterbi did run restricted."""
    chain, groups, hmm = wcofs
    thetas: list[float] = []
    real = restricted.restricted_viterbi

    def spy(*args: Any) -> Any:
        thetas.append(float(args[12]))
        return real(*args)

    monkeypatch.setattr(restricted, "restricted_viterbi", spy)
    rng = np.random.default_rng(21)
    for k in range(12):
        start = int(rng.integers(chain.n))
        path, obs = simulate(chain, start, [1, 3, 40, 100][k % 4], seed=100 + k)
        obs = obs.copy()
        if k % 3 == 1:
            obs[rng.random(obs.size) < 0.15] = rng.integers(0, 9)
        log = make_log(chain, path, obs, end=k % 2 == 0)
        options = [
            LocalizeOptions(),
            LocalizeOptions(start="neighbourhood", start_ring=2),
            LocalizeOptions(start="uniform"),
            LocalizeOptions(end="hard", end_radius_km=12.0),
        ][k % 4]
        try:
            plain = localize(hmm, log, replace(options, method="checkpointed"), groups=groups)
        except ImpossibleLogError as exc:
            with pytest.raises(ImpossibleLogError) as info:
                localize(hmm, log, replace(options, method="fused"), groups=groups)
            assert info.value.step == exc.step
            continue
        fused = localize(hmm, log, options, groups=groups)  # auto: fused on this model
        np.testing.assert_array_equal(fused.cells, plain.cells)
        assert fused.log_probability == plain.log_probability
        np.testing.assert_array_equal(fused.credible.n_cells, plain.credible.n_cells)
        np.testing.assert_allclose(fused.credible.area_km2, plain.credible.area_km2, rtol=1e-12)
        np.testing.assert_allclose(fused.posterior, plain.posterior, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(fused.regions.absorption, plain.regions.absorption, rtol=1e-10, atol=1e-15)
        assert fused.log_likelihood == pytest.approx(plain.log_likelihood, rel=1e-12)
        assert fused.regions.labels == plain.regions.labels and fused.regions.final == plain.regions.final
    assert any(t > 0 for t in thetas)


def test_fused_forward_windows_are_the_successor_hull(
    wcofs: tuple[Chain, Groups, CompassHMM], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each forward step's window is exactly [lowest, highest + 1) of the successors of the cells
    holding mass (the search stops within halo ids of the ends), on the sample and random chains."""
    seen: list[tuple[Any, ...]] = []
    real = posterior.push_forward

    def spy(*args: Any) -> Any:
        res = real(*args)
        seen.append(args[:4] + (args[10].copy(), args[11].copy()))  # before the backward pass
        return res

    monkeypatch.setattr(posterior, "push_forward", spy)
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
                [code[ptr[blk[t], i] : ptr[blk[t], i + 1]] & np.uint32(CELL_MASK) for i in live] + [np.zeros(0)]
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
            localize(hmm, tiny_log(chain, o), LocalizeOptions(end="ignore"))
        assert got.value.step == ref.value.step == step and str(got.value) == str(ref.value)
    # the end fix: cell 5 is three steps away
    with pytest.raises(ImpossibleLogError, match="end fix") as info:
        localize(
            hmm,
            tiny_log(chain, np.array([2, 2], dtype=np.int8), end_cell=5),
            LocalizeOptions(end="hard", end_radius_km=0.1),
        )
    assert info.value.step == 1


def test_fused_workspaces_across_shapes_and_threads(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    """Per-thread buffers are reused across calls of different lengths and models and by
    several threads at once (the kernels release the GIL): every track equals the one computed
    alone."""
    chain, groups, hmm = wcofs
    small = CompassHMM(random_chain(3, 2, 3))
    jobs = []
    for k in range(16):
        path, obs = simulate(
            chain, int(np.random.default_rng(k).integers(chain.n)), [5, 60, 100, 60][k % 4], seed=200 + k
        )
        jobs.append(make_log(chain, path, obs, end=k % 2 == 1))
    ref = [localize(hmm, log, LocalizeOptions(method="checkpointed"), groups=groups) for log in jobs]
    tiny_obs = np.array([2, 0, 4, 6, 8], dtype=np.int8)
    tiny_ref = localize(small, tiny_log(small.chain, tiny_obs), LocalizeOptions(end="ignore", method="checkpointed"))

    def run(k: int) -> Any:
        if k % 5 == 4:  # another model and length in between
            tr = localize(small, tiny_log(small.chain, tiny_obs), LocalizeOptions(end="ignore"))
            np.testing.assert_array_equal(tr.cells, tiny_ref.cells)
        return localize(hmm, jobs[k % len(jobs)], groups=groups)

    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(run, range(48)))
    for k, tr in enumerate(got):
        r = ref[k % len(jobs)]
        np.testing.assert_array_equal(tr.cells, r.cells)
        np.testing.assert_array_equal(tr.credible.n_cells, r.credible.n_cells)
        np.testing.assert_allclose(tr.posterior, r.posterior, rtol=1e-12, atol=1e-300)


def test_fused_limit_and_weight_tables_fall_back(
    wcofs: tuple[Chain, Groups, CompassHMM], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Above FUSED_MAX_ENTRIES "auto" takes the checkpointed kernels; without weight tables
    the fused kernels form the products themselves: the same answers either way."""
    chain, _, hmm = wcofs
    path, obs = simulate(chain, 700, 30, seed=31)
    pi = start_distribution(chain.grid, float(chain.grid.lon[700]), float(chain.grid.lat[700]), "neighbourhood", ring=1)
    ref = forward_backward(hmm, obs, pi, path=path, marginals=True, method="fused")
    monkeypatch.setattr(posterior, "FUSED_MAX_ENTRIES", 10)
    assert_same_posterior(forward_backward(hmm, obs, pi, path=path, marginals=True), ref)
    monkeypatch.setattr(structures, "WEIGHT_TABLE_MAX_BYTES", 0)
    bare = CompassHMM(chain)
    assert bare.successors(0).w.shape[1] == 0
    assert_same_posterior(forward_backward(bare, obs, pi, path=path, marginals=True, method="fused"), ref)
    log = make_log(chain, path, obs)
    np.testing.assert_array_equal(
        localize(bare, log, LocalizeOptions(method="fused")).cells,
        localize(hmm, log, LocalizeOptions(method="checkpointed")).cells,
    )
    with pytest.raises(ValueError, match="method"):
        forward_backward(hmm, obs, pi, method="fast")


def test_weight_table_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    """Tables stop at the per-model budget; records without them (and logs mixing records with
    and without) give the same answers as with them."""
    chain = random_chain(5, 3, 3, n_records=3, density=0.5)
    rng = np.random.default_rng(5)
    obs = rng.integers(0, 9, 12).astype(np.int8)
    pi = rng.random(chain.n)
    full = CompassHMM(chain)
    refs = [forward_backward(full, obs, pi, start_record=r, marginals=True, method="fused") for r in range(3)]
    one = 9 * 8 * full.successors(0).p.size  # one table of record 0
    monkeypatch.setattr(structures, "WEIGHT_TABLES_TOTAL_BYTES", one)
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
    chain = random_chain(7, 3, 3, n_records=3, density=0.5)
    hmm = CompassHMM(chain)
    one = hmm.fused_plan([1])
    assert hmm.fused_plan([1]) is one and one.code is hmm.successors(1).code
    assert one.logp_d is hmm.predecessors(1).logp and one.w_d is hmm.pull_weights(1)
    assert one.halo == hmm.links(1, "src").halo
    assert one.weight == hmm.successors(1).p_min * float(hmm.Q.min())
    two = hmm.fused_plan([0, 2])
    assert hmm.fused_plan([0, 2]) is not two and list(hmm._plans) == [1]
    ptr, (code,) = structures.stack([hmm.successors(0), hmm.successors(2)], ("code",))
    np.testing.assert_array_equal(two.ptr, ptr)
    np.testing.assert_array_equal(two.code, code)
    np.testing.assert_array_equal(two.logp_error, [hmm.successors(r).logp_error for r in (0, 2)])


def test_path_marginals_read_inside_the_windows_only() -> None:
    """The marginal of a path's cell is read from its row inside the row's window, 0 outside
    (where a reused buffer holds stale values); cell areas are computed once per grid."""
    rng = np.random.default_rng(3)
    gam = rng.random((6, 10))
    win = np.array([[0, 10], [2, 5], [3, 4], [0, 0], [9, 10], [4, 8]], dtype=np.int64)
    path = np.array([7, 4, 5, 0, 9, 3], dtype=np.int64)
    expect = [gam[t, j] if win[t, 0] <= j < win[t, 1] else 0.0 for t, j in enumerate(path)]
    np.testing.assert_array_equal(path_marginals(gam, win, path), expect)
    grid = regular_grid(2, 3)
    assert cell_areas_km2(grid) is cell_areas_km2(grid)
    np.testing.assert_array_equal(cell_areas_km2(grid), grid.area_m2 / 1e6)
