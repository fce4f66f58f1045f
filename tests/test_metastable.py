"""Metastable regions: analytic fields with known almost-invariant sets, the figures against
independently simulated chains (Monte Carlo), the sample's regions, persistence and the CLI."""

from __future__ import annotations

import dataclasses
import functools
import json

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from driftloc import fields
from driftloc.analysis import metastable_regions, region_at
from driftloc.analysis.coherent import singular_pairs, transfer_operator
from driftloc.analysis.exits import open_edge_outflow
from driftloc.analysis.figures import hitting_within, one_step_retention, residence_steps, retention_after
from driftloc.analysis.metastable import absorbing_chain
from driftloc.analysis.spectral import choose_k, flux_chain, leading_eigenpairs, occupation_measure, transpose
from driftloc.cellmap import build_chain
from driftloc.cli import main
from driftloc.errors import ModelError
from driftloc.model import load_model, save_model
from tests.support.hypothesis_profiles import examples

DT = 43200.0


# ----------------------------------------------------------------------------- Monte Carlo reference


def simulate(P: sp.spmatrix, start: np.ndarray, steps: int, rng: np.random.Generator) -> np.ndarray:
    """``(steps + 1, M)`` cells of M independent walkers of the chain ``P`` (dense rows, inverse
    CDF sampling), started at ``start``; a walker that leaves through an open edge (a row's
    deficit) is at N from then on. Shares no code with driftloc."""
    n = P.shape[0]
    dense = np.zeros((n + 1, n + 1))
    dense[:n, :n] = np.asarray(P.todense())
    dense[:n, n] = np.clip(1.0 - dense[:n, :n].sum(axis=1), 0.0, None)
    dense[n, n] = 1.0
    cum = np.cumsum(dense, axis=1)
    cum[:, -1] = 1.0 + 1e-12
    path = np.empty((steps + 1, start.size), dtype=np.int64)
    path[0] = start
    for t in range(steps):
        u = rng.random(start.size)
        path[t + 1] = (u[:, None] >= cum[path[t]]).sum(axis=1)
    return path


def outside(values: np.ndarray, fill) -> np.ndarray:  # noqa: ANN001
    """``values`` per cell with one more entry, ``fill``, for the walkers that left (index N)."""
    return np.append(values, np.asarray(fill, dtype=np.asarray(values).dtype))


def starts_in(cells: np.ndarray, weight: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    return rng.choice(cells, size=m, p=weight[cells] / weight[cells].sum())


def close(mc: float, value: float, m: int) -> bool:
    """``value`` within 5 binomial standard errors (plus a little) of the Monte Carlo estimate."""
    sd = np.sqrt(max(value * (1 - value), 1e-4) / m)
    return abs(mc - value) <= 5 * sd + 2e-3


# ----------------------------------------------------------------------------- analytic fields


def test_two_basins_joined_by_a_strait_are_the_two_regions():
    layer, left, right = fields.two_basins(side=20, strait=2, gap=4)
    chain = build_chain(layer, dt=DT, littoral=0)
    ms = metastable_regions(chain)
    assert ms.k == 2 and ms.k_rule == "spectral gap"
    g = chain.grid
    in_left, in_right = left.ravel()[g.index], right.ravel()[g.index]
    share = np.array([[np.mean(ms.label[basin] == r) for r in range(2)] for basin in (in_left, in_right)])
    # each basin is (almost all of) one region, and not the same one
    assert share.max(axis=1).min() > 0.95
    assert np.argmax(share[0]) != np.argmax(share[1])
    for r in ms.regions:
        assert r.retention > 0.99 and r.residence_days is not None and r.residence_days > 100
        assert r.exit_probability == {"1d": 0.0, "7d": 0.0, "30d": 0.0}  # closed coast: no open edge


def test_double_gyre_gives_its_two_gyres():
    chain = build_chain(fields.double_gyre(ny=30, nx=60), dt=DT, littoral=0)
    ms = metastable_regions(chain)
    assert ms.k == 2
    img = chain.grid.to_grid(ms.label.astype(float))
    halves = [img[:, :30], img[:, 30:]]
    own = [np.mean(h == np.bincount(h[h >= 0].astype(int)).argmax()) for h in halves]
    assert min(own) > 0.9
    assert (
        np.bincount(halves[0][halves[0] >= 0].astype(int)).argmax()
        != np.bincount(halves[1][halves[1] >= 0].astype(int)).argmax()
    )


def test_gyres_beside_an_outflow_are_two_regions_and_the_strip_drains():
    """Open edges: the double gyre beside a strip whose current leaves the grid. The two gyres
    are the two regions that hold water (> 90 % per step), the strip (all of whose water leaves
    within a step) goes with the outside state. The one-step conditioning of before (each row
    divided by its sum) made each of those cells a trap of the conditioned chain."""
    layer, west, east, strip = fields.gyres_with_outflow()
    chain = build_chain(layer, dt=DT, littoral=0)
    assert chain.leaks and (chain.exit_probability(0)[strip.ravel()[chain.grid.index]] == 1.0).all()
    ms = metastable_regions(chain)
    assert ms.k == 3 and ms.k_rule == "spectral gap"
    g = chain.grid
    lab = {name: ms.label[m.ravel()[g.index]] for name, m in (("west", west), ("east", east), ("strip", strip))}
    out = [r for r in ms.regions if r.outside]
    assert len(out) == 1 and ms.info()["outside_region"] == out[0].id
    assert np.all(lab["strip"] == out[0].id - 1)  # the strip drains
    held = []
    for name in ("west", "east"):
        inside = lab[name][lab[name] >= 0]
        top = np.bincount(inside).argmax()
        # (the gyre's edge next to the strip drains with it)
        assert np.mean(inside == top) > 0.9 and np.mean(lab[name] == top) > 0.5, name
        assert top != out[0].id - 1
        held.append(int(top))
    assert held[0] != held[1]
    for r in held:
        reg = ms.regions[r]
        assert reg.retention > 0.9 and not reg.outside and reg.exit_probability["1d"] < 0.01
    assert out[0].retention < 0.1 and out[0].exit_probability["1d"] > 0.9


def test_absorbing_chain_is_the_open_chain_with_its_outside_state():
    P = sp.csr_matrix(np.array([[0.5, 0.3], [0.0, 0.0]]))  # cell 1 leaves surely, cell 0 by 0.2
    A = absorbing_chain(P, np.array([0.2, 1.0])).toarray()
    np.testing.assert_allclose(A, [[0.5, 0.3, 0.2], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match="exit probability"):
        absorbing_chain(P, np.array([0.2]))


def test_multilevel_keeps_the_outside_state_of_an_open_chain_apart():
    layer, *_ = fields.gyres_with_outflow(ny=24, nx_gyres=72, nx_outflow=8)
    chain = build_chain(layer, dt=DT, littoral=0)
    direct = metastable_regions(chain, k=3)
    multi = metastable_regions(chain, k=3, direct_limit=600)  # 1,920 cells + outside -> 481 blocks
    assert direct.solver == "arpack" and multi.solver.startswith("multilevel 1921 > 481")
    np.testing.assert_allclose(multi.values[:4], direct.values[:4], atol=1e-3)
    assert [r.outside for r in multi.regions] == [r.outside for r in direct.regions]
    agree = sum(
        np.max(np.bincount(multi.label[direct.label == r].astype(np.int64) + 1, minlength=5)) for r in range(-1, 3)
    )
    assert agree / chain.n > 0.95


def test_gyre_lattice_number_of_regions_from_the_spectral_gap():
    chain = build_chain(fields.gyre_lattice(40, 60, rows=2, cols=3, amplitude=0.1), dt=DT, littoral=0)
    ms = metastable_regions(chain)
    assert ms.k == 6
    img = chain.grid.to_grid(ms.label.astype(float))
    seen = set()
    for i in range(2):
        for j in range(3):
            block = img[i * 20 + 4 : i * 20 + 16, j * 20 + 4 : j * 20 + 16]  # gyre cores
            vals, counts = np.unique(block[block >= 0], return_counts=True)
            assert counts.max() / block.size > 0.9
            seen.add(int(vals[np.argmax(counts)]))
    assert seen == set(range(6))


def test_multilevel_solver_agrees_with_arpack_on_the_full_chain():
    chain = build_chain(fields.gyre_lattice(60, 90, rows=2, cols=3, amplitude=0.1), dt=DT, littoral=0)
    direct = metastable_regions(chain)
    multi = metastable_regions(chain, direct_limit=1500)  # 5,400 cells -> 1,350 blocks
    assert direct.solver == "arpack" and multi.solver == "multilevel 5400 > 1350"
    np.testing.assert_allclose(multi.values[:7], direct.values[:7], atol=1e-4)
    assert multi.k == direct.k == 6
    # the same partition (transition zone included) up to the numbering
    agree = sum(
        np.max(np.bincount(multi.label[direct.label == r].astype(np.int64) + 1, minlength=8)) for r in range(-1, 6)
    )
    assert agree / chain.n > 0.97


def test_choose_k_takes_the_widest_separation_of_time_scales():
    lam = np.array([1.0, 0.999, 0.998, 0.997, 0.9, 0.89, 0.88])
    assert choose_k(lam, 6) == 4
    assert choose_k(np.array([1.0, 0.99, 0.5, 0.49]), 3) == 2


def test_open_edge_outflow_is_the_downstream_edge():
    chain = build_chain(fields.uniform_drift(ny=6, nx=8, u=0.2, v=0.0), dt=DT, littoral=0)
    g = chain.grid
    mask = open_edge_outflow(g, chain.u[0], chain.v[0])
    np.testing.assert_array_equal(mask, g.ix == 7)
    mask_back = open_edge_outflow(g, -chain.u[0], chain.v[0])
    np.testing.assert_array_equal(mask_back, g.ix == 0)


# ----------------------------------------------------------------------------- figures vs Monte Carlo


@settings(max_examples=examples(12), deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(6, 24), k=st.integers(1, 3))
def test_figures_match_simulated_chains(seed, n, k):
    """Retention (one step, n steps), residence (exact and horizon + tail) and exit probabilities
    of random regions on random sparse chains, against independently simulated walkers."""
    rng = np.random.default_rng(seed)
    dense = rng.random((n, n)) * (rng.random((n, n)) < 0.35)
    dense[np.arange(n), np.arange(n)] += 1.5 * rng.random(n) + 0.2  # sticky: regions are kept a while
    dense /= dense.sum(axis=1, keepdims=True)
    P = sp.csr_matrix(dense)
    label = rng.integers(-1, k, size=n).astype(np.int16)
    label[:k] = np.arange(k)  # every region has a cell
    exit_mask = rng.random(n) < 0.15
    keep = 1.0 - exit_mask
    weight = rng.random(n) + 0.1
    m = 6000
    for r in range(k):
        cells = np.flatnonzero(label == r)
        path = simulate(P, starts_in(cells, weight, m, rng), 40, rng)
        inside = label[path] == r
        exited = np.cumsum(exit_mask[path[1:]], axis=0) > 0
        # retention: inside after 1 / 3 steps and not through an exit on the way
        stayed_in_domain = ~exited
        ret1 = one_step_retention(P, label, k, weight, keep)[r]
        assert close(np.mean(inside[1] & stayed_in_domain[0]), ret1, m)
        ret3 = retention_after([P], label, k, weight, 3, keep)[r]
        alive3 = stayed_in_domain[2]
        assert close(np.mean(inside[3] & alive3), ret3, m)
        # exit within 1, 5, 20 steps
        h = hitting_within([P], exit_mask, [1, 5, 20])
        for j, steps in enumerate((1, 5, 20)):
            mc = np.mean(exited[steps - 1])
            est = float(weight[cells] @ h[j, cells] / weight[cells].sum())
            assert close(mc, est, m)
        # residence: first step out of the region or into an exit state
        out = (~inside[1:]) | (exit_mask[path[1:]])
        done = out.any(axis=0)
        if done.mean() > 0.995:  # (walkers still inside after 40 steps make the mean unknown)
            t_mc = np.argmax(out, axis=0) + 1
            exact, solved = residence_steps(P, transpose(P), label, k, weight, 40, keep=keep)
            tail, tsolved = residence_steps(P, transpose(P), label, k, weight, 40, keep=keep, direct_limit=0)
            assert solved.all() and not tsolved.any()
            se = t_mc.std() / np.sqrt(m)
            assert abs(t_mc.mean() - exact[r]) <= 5 * se + 0.02 * exact[r]
            assert abs(tail[r] - exact[r]) <= 0.02 * exact[r]


def test_sample_regions_retention_matches_simulation(wcofs_model):
    """The sample's regions as `driftloc analyze` reports them, checked by simulating the chain."""
    ms = wcofs_model.metastable
    P = wcofs_model.chain.P[0]
    area = wcofs_model.chain.grid.area_m2
    rng = np.random.default_rng(1)
    m = 4000
    for reg in ms.regions:
        cells = np.flatnonzero(ms.label == reg.id - 1)
        path = simulate(P, starts_in(cells, area, m, rng), 2, rng)
        gone = outside(ms.exit_mask, True)  # an exit state, or out through an open edge
        ok = (outside(ms.label, -1)[path] == reg.id - 1) & ~gone[path]
        assert close(np.mean(ok[1]), reg.retention, m)
        # one day = 2 steps: inside at step 2, not gone at step 1 or 2
        assert close(np.mean(ok[2] & ~gone[path[1]]), reg.retention_day, m)


def test_sample_has_regions_that_hold_drifters(wcofs_model):
    """Issue 16's done-when: the default model has at least 2 regions that keep more than 90 % of
    their water per step. With open edges the spectral part sees the chain with its absorbing
    outside state (before, the chain conditioned one step at a time on staying found one such
    region, k = 2: its 56 cells whose water all leaves were traps of that chain). The gap gives
    k = 3: the recirculating interior, the northern eddy, and the water that drains out of the
    box, which holds the outside state."""
    ms = wcofs_model.metastable
    assert ms.method == "metastable" and ms.k >= 3 and ms.k_rule == "spectral gap"
    held = [r for r in ms.regions if r.retention > 0.9]
    assert len(held) >= 2 and not any(r.outside for r in held)
    assert max(r.retention for r in ms.regions) > 0.95
    drain = [r for r in ms.regions if r.outside]
    assert len(drain) == 1 and drain[0].exit_probability["7d"] > 0.5  # the draining region
    # open edges: leaving is the chain's own exit (no proxy cells)
    assert ms.exit_rule == "absorbing exit state" and ms.exit_cells == 0
    assert sum(r.cells for r in ms.regions) + int((ms.label < 0).sum()) == wcofs_model.chain.n


# ----------------------------------------------------------------------------- time-varying chains


def test_coherent_sets_of_a_moving_double_gyre_match_simulation():
    layer = fields.double_gyre(ny=24, nx=48, eps=0.25, n_records=6, record_s=DT, period_s=3 * 86400.0)
    chain = build_chain(layer, dt=DT, littoral=0, time_varying=True)
    ms = metastable_regions(chain)
    assert ms.method == "coherent" and ms.k == 2 and ms.label_end is not None
    area = chain.grid.area_m2
    rng = np.random.default_rng(3)
    m = 4000
    for reg in ms.regions:
        assert reg.coherence > 0.85 and reg.retention_occupation is None
        cells = np.flatnonzero(ms.label == reg.id - 1)
        pos = starts_in(cells, area, m, rng)
        for P in chain.P:  # the horizon: one step per record
            pos = simulate(P, pos, 1, rng)[1]
            assert (pos < chain.n).all()  # no water crosses the gyres' edges
        assert close(np.mean(ms.label_end[pos] == reg.id - 1), reg.coherence, m)


def walk_horizon(chain, start: np.ndarray, steps: int, rng: np.random.Generator) -> np.ndarray:
    """``(steps + 1, M)`` cells of walkers of a time-varying chain: step t with ``chain.P[t]``
    (the last matrix held past the horizon), N once a walker has left (:func:`simulate`)."""
    path = [start]
    for t in range(steps):
        path.append(simulate(chain.P[min(t, len(chain.P) - 1)], path[-1], 1, rng)[1])
    return np.stack(path)


def check_coherent_figures(chain, ms, rng: np.random.Generator, m: int) -> None:
    """Each coherent set's per-step retention (its T-th power: the probability that a drifter
    placed in A_0 by area is in A_T, inside the domain, after the horizon's T steps) and its
    exit probabilities within 1 / 7 / 30 days, against walkers of the leaking chain."""
    T = len(chain.P)
    day = int(round(86400.0 / chain.dt))
    end = outside(ms.label_end, -1)  # a walker that left is in no set
    for reg in ms.regions:
        cells = np.flatnonzero(ms.label == reg.id - 1)
        path = walk_horizon(chain, starts_in(cells, chain.grid.area_m2, m, rng), 30 * day, rng)
        assert close(np.mean(end[path[T]] == reg.id - 1), reg.retention**T, m), reg
        assert reg.retention_day == pytest.approx(reg.retention**day, rel=1e-5, abs=1e-6)
        for key, days in (("1d", 1), ("7d", 7), ("30d", 30)):
            assert close(np.mean(path[days * day] == chain.n), reg.exit_probability[key], m), (reg, key)


def test_coherent_sets_of_a_moving_double_gyre_beside_an_outflow():
    """An open time-varying chain: the time-periodic double gyre (its separatrix oscillating,
    two periods over the 6-day horizon) beside a strip whose current leaves the grid within a
    step. The SVD sees each step with its absorbing outside state: k = 3 by the gap, one set per
    gyre (core; its end set in the same gyre) keeping > 95 % per step, and the strip in the set
    whose end holds the outside state (with the east gyre's outer ring, which passes along the
    strip). The one-step conditioning of before (each row divided by its sum) made each strip
    cell that loses all its water a trap: k = 4 by the gap, singular values 1, 1, 1 and
    one-trap-cell "sets"."""
    layer, west, east, strip = fields.gyres_with_outflow(eps=0.1, n_records=13, record_s=DT, period_s=3 * 86400.0)
    chain = build_chain(layer, dt=DT, littoral=0, time_varying=True)
    g = chain.grid
    in_west, in_east, in_strip = (mask.ravel()[g.index] for mask in (west, east, strip))
    assert len(chain.P) == 12 and (chain.exit_probability(0)[in_strip] == 1.0).all()
    ms = metastable_regions(chain)
    assert ms.method == "coherent" and ms.k == 3 and ms.k_rule == "spectral gap"
    assert ms.values[0] == pytest.approx(1.0, abs=1e-9) and ms.values[1] < 1.0 - 1e-3
    out = [r for r in ms.regions if r.outside]
    assert len(out) == 1 and ms.info()["outside_region"] == out[0].id
    drain = out[0].id - 1
    assert np.all(ms.label[in_strip] == drain)  # the outflow goes with the outside state
    assert np.mean(ms.label[in_west] == drain) < 0.05
    held = []
    for name, gyre in (("west", in_west), ("east", in_east)):
        lab = ms.label[gyre]
        kept = lab[(lab >= 0) & (lab != drain)]
        top = int(np.bincount(kept).argmax())
        assert np.mean(kept == top) > 0.9 and np.mean(lab == top) > 0.2, name  # (its core: 39 / 29 %)
        assert np.mean(gyre[ms.label_end == top]) > 0.9, name  # its end set is in the same gyre
        held.append(top)
    assert held[0] != held[1]
    for r in held:
        reg = ms.regions[r]
        assert reg.retention > 0.95 and not reg.outside and reg.exit_probability["1d"] < 0.01
    assert out[0].retention < 0.1 and out[0].exit_probability["1d"] > 0.5
    check_coherent_figures(chain, ms, np.random.default_rng(5), 3000)


def test_transfer_operator_of_a_leaking_chain_needs_its_outside_state():
    """With the outside state in the end space (and no start mass there) the normalised operator
    of a leaking chain keeps singular value 1 with a constant start function; without it the
    leading singular value is below 1 (water is lost) and its function is not constant."""
    rng = np.random.default_rng(2)
    n = 30
    mats, exits = [], []
    for _ in range(3):
        dense = rng.random((n, n)) * (rng.random((n, n)) < 0.3) + np.eye(n)
        leak = np.where(rng.random(n) < 0.3, rng.random(n), 0.0)
        dense *= ((1.0 - leak) / dense.sum(axis=1))[:, None]
        mats.append(sp.csr_matrix(dense))
        exits.append(leak)
    p = rng.random(n) + 0.5
    closed = transfer_operator([absorbing_chain(P, e) for P, e in zip(mats, exits, strict=True)], p)
    assert closed.n == n and closed.n_end == n + 1 and closed.q.sum() == pytest.approx(1.0)
    sv = singular_pairs(closed, 3)
    assert sv.values[0] == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(sv.functions[:, 0], sv.functions[0, 0], rtol=1e-6)
    lossy = singular_pairs(transfer_operator(mats, p), 3)
    assert lossy.values[0] < 0.99 and np.ptp(lossy.functions[:, 0]) > 0.1 * np.abs(lossy.functions[:, 0]).max()
    with pytest.raises(ValueError, match="start density"):
        transfer_operator(mats, np.append(p, [1.0, 1.0]))


@functools.lru_cache(maxsize=1)
def small_grid_chain():
    """A 24-cell chain whose grid (and cell areas) the random time-varying chains borrow."""
    return build_chain(fields.uniform_drift(ny=4, nx=6), dt=21600.0, littoral=0)


@settings(max_examples=examples(10), deadline=None)
@given(seed=st.integers(0, 10_000), blocks=st.integers(2, 3), T=st.integers(2, 5))
def test_coherent_figures_match_simulated_time_varying_chains(seed, blocks, T):
    """Random leaking time-varying chains (sticky blocks, some cells losing part or all of their
    water each step): whatever sets the SVD finds, their per-step retention and exit
    probabilities match walkers of the chain itself."""
    rng = np.random.default_rng(seed)
    base = small_grid_chain()
    n = base.n
    block = rng.integers(0, blocks, size=n)
    block[:blocks] = np.arange(blocks)
    mats, exits = [], []
    for _ in range(T):
        dense = rng.random((n, n)) * (rng.random((n, n)) < 0.4)
        dense *= np.where(block[:, None] == block[None, :], 1.0, 0.03)
        dense[np.arange(n), np.arange(n)] += 0.2
        u = rng.random(n)
        leak = np.where(u < 0.05, 1.0, np.where(u < 0.2, 0.1 * rng.random(n), 0.0))
        dense *= ((1.0 - leak) / dense.sum(axis=1))[:, None]
        mats.append(sp.csr_matrix(dense))
        exits.append(leak)
    times = base.times[0] + np.arange(T) * np.timedelta64(int(base.dt), "s")
    zero = np.zeros((T, n))
    chain = dataclasses.replace(base, P=tuple(mats), exit=tuple(exits), edges="open", u=zero, v=zero, times=times)
    ms = metastable_regions(chain)
    assert ms.method == "coherent" and ms.values[0] == pytest.approx(1.0, abs=1e-9)
    assert sum(r.outside for r in ms.regions) <= 1
    check_coherent_figures(chain, ms, rng, 3000)


# ----------------------------------------------------------------------------- a drifter's region


def test_region_at_posterior_and_cell(wcofs_model):
    ms = wcofs_model.metastable
    a = int(np.flatnonzero(ms.label == 0)[0])
    b = int(np.flatnonzero(ms.label == 1)[0])
    post = np.zeros(ms.label.size)
    post[a], post[b] = 3.0, 1.0
    got = region_at(ms, posterior=post)
    assert got.region == 1
    assert got.probabilities[1] == pytest.approx(0.75) and got.probabilities[2] == pytest.approx(0.25)
    assert got.transition == pytest.approx(0.0, abs=1e-12)
    assert got.exit_7d == pytest.approx(0.75 * ms.exit_within[1, a] + 0.25 * ms.exit_within[1, b], rel=1e-6)
    at_b = region_at(ms, cell=b)
    assert at_b.region == 2 and at_b.probabilities[2] == 1.0
    t = int(np.flatnonzero(ms.label < 0)[0])
    assert region_at(ms, cell=t).region is None and region_at(ms, cell=t).transition == 1.0
    with pytest.raises(ValueError, match="posterior has"):
        region_at(ms, posterior=np.ones(3))
    with pytest.raises(ValueError, match="outside"):
        region_at(ms, cell=-1)


# ----------------------------------------------------------------------------- artifact and CLI


def test_saved_regions_load_back_and_version_1_models_still_load(wcofs_model, tmp_path):
    loaded = load_model(wcofs_model.path)
    assert loaded.metastable is not None
    assert loaded.metastable.summary() == wcofs_model.metastable.summary()
    np.testing.assert_array_equal(loaded.metastable.label, wcofs_model.metastable.label)
    np.testing.assert_array_equal(loaded.metastable.exit_mask, wcofs_model.metastable.exit_mask)
    # a version-1 artifact: no metastable file, no metastable section
    old = save_model(wcofs_model, tmp_path / "old")
    (old.path / "metastable.npz").unlink()
    doc = json.loads((old.path / "model.json").read_text())
    doc["format_version"] = 1
    doc["meta"]["format_version"] = 1
    del doc["metastable"], doc["files"]["metastable.npz"]
    (old.path / "model.json").write_text(json.dumps(doc))
    v1 = load_model(old.path)
    assert v1.metastable is None and v1.groups.summary() == wcofs_model.groups.summary()
    assert main(["analyze", str(old.path), "--json"]) == 0


def test_tampered_metastable_file_is_refused(wcofs_model, tmp_path):
    m = save_model(wcofs_model, tmp_path / "m")
    with open(m.path / "metastable.npz", "ab") as f:
        f.write(b"x")
    with pytest.raises(ModelError, match="metastable.npz"):
        load_model(m.path)


def test_analyze_json_lists_the_regions_and_plot_draws_them(wcofs_model, tmp_path, capsys):
    png = tmp_path / "regions.png"
    assert main(["analyze", str(wcofs_model.path), "--json", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"attractors", "transient_groups", "metastable"} <= out.keys()
    assert len(out["metastable"]) == wcofs_model.metastable.k
    for r in out["metastable"]:
        assert {"id", "cells", "area_km2", "retention", "residence_days", "exit_probability"} <= r.keys()
        assert set(r["exit_probability"]) == {"1d", "7d", "30d"}
        assert 0.0 <= r["exit_probability"]["1d"] <= r["exit_probability"]["7d"] <= r["exit_probability"]["30d"] <= 1
    assert png.stat().st_size > 10_000
    assert main(["analyze", str(wcofs_model.path)]) == 0
    assert "metastable regions" in capsys.readouterr().out


def test_bad_number_of_regions_is_refused(wcofs_chain):
    with pytest.raises(ValueError, match="number of regions"):
        metastable_regions(wcofs_chain, k=1)


def test_occupation_measure_and_flux_chain_are_probability_objects(wcofs_chain):
    P = absorbing_chain(wcofs_chain.P[0], wcofs_chain.exit_probability(0))  # the open sample + outside
    nu = np.append(np.full(wcofs_chain.n, 1.0 / wcofs_chain.n), 0.0)  # nobody starts outside
    mu = occupation_measure([P], [transpose(P)], nu, 10)
    assert mu.sum() == pytest.approx(1.0) and (mu >= nu / 10 - 1e-15).all()
    flux = flux_chain(P, mu)
    eig = leading_eigenpairs(flux, 4)
    assert eig.values[0] == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(eig.functions[:, 0], eig.functions[0, 0], rtol=1e-6)  # constant
    assert (eig.residuals < 1e-8).all()


def test_residence_tail_is_exact_for_a_geometric_survival():
    # region {0, 1}: each step stays with probability 0.95 (split over both cells), leaves to 2
    P = sp.csr_matrix(np.array([[0.5, 0.45, 0.05], [0.45, 0.5, 0.05], [0.0, 0.0, 1.0]]))
    label = np.array([0, 0, -1], dtype=np.int16)
    w = np.array([0.3, 0.7, 1.0])
    exact, solved = residence_steps(P, transpose(P), label, 1, w, horizon=3)
    tail, tsolved = residence_steps(P, transpose(P), label, 1, w, horizon=3, direct_limit=0)
    assert solved[0] and not tsolved[0]
    assert exact[0] == pytest.approx(20.0) and tail[0] == pytest.approx(20.0)
