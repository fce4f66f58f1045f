"""Long-term analysis against hand-built chains and brute force (property-based)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from hypothesis import example, given, settings
from hypothesis import strategies as st

from driftloc import fields
from driftloc.analysis import analyze, groups_dataset
from driftloc.cellmap import build_chain
from tests.support.hypothesis_profiles import examples


def chain(n: int, edges: dict[int, dict[int, float]]) -> sp.csr_matrix:
    rows, cols, vals = [], [], []
    for i, out in edges.items():
        for j, p in out.items():
            rows.append(i)
            cols.append(j)
            vals.append(p)
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


def test_two_sinks_with_boundary_cell():
    # 0 and 4 absorbing; 1 -> 0; 3 -> 4; 2 -> 1 or 3
    P = chain(5, {0: {0: 1}, 1: {0: 0.5, 1: 0.5}, 2: {1: 0.5, 3: 0.5}, 3: {4: 1}, 4: {4: 1}})
    g = analyze(P)
    assert g.n_attractors == 2
    assert [g.label_of(c) for c in range(5)] == ["B_1", "B(1)", "B(1,2)", "B(2)", "B_2"]
    X = g.absorption.toarray()
    np.testing.assert_allclose(X[2], [0.5, 0.5])
    np.testing.assert_allclose(X[1], [1.0, 0.0])
    # expected steps: cell 1 leaves with prob 1/2 per step -> 2 steps; cell 2: 1 + (2 + 1)/2
    np.testing.assert_allclose(g.time_to_absorption, [0, 2, 2.5, 1, 0])


def test_cycle_is_one_attractor_and_transient_chain_feeds_it():
    # 0 -> 1 -> 2 -> 3 -> (4 <-> 5 <-> 6 cycle)
    P = chain(7, {0: {1: 1}, 1: {2: 1}, 2: {3: 1}, 3: {4: 1}, 4: {5: 1}, 5: {6: 1}, 6: {4: 1}})
    g = analyze(P)
    assert g.n_attractors == 1 and int(g.attractor_sizes[0]) == 3
    assert (g.attractor[:4] == -1).all() and (g.attractor[4:] == 0).all()
    assert [t.label for t in g.transient_groups] == ["B(1)"]
    np.testing.assert_allclose(g.time_to_absorption[:4], [4, 3, 2, 1])
    s = g.summary()
    assert s["attractors"] == [{"index": 1, "label": "B_1", "cells": 3}]
    assert s["transient_groups"][0]["domiciles"] == [1] and s["transient_groups"][0]["cells"] == 4


def test_transient_scc_with_three_domiciles():
    # 0 <-> 1 transient SCC leaking to three sinks 2, 3, 4
    P = chain(5, {0: {1: 0.5, 2: 0.5}, 1: {0: 0.4, 3: 0.3, 4: 0.3}, 2: {2: 1}, 3: {3: 1}, 4: {4: 1}})
    g = analyze(P)
    assert g.label_of(0) == "B(1,2,3)" and g.kind_of(0) == "boundary"
    X = g.absorption.toarray()
    np.testing.assert_allclose(X[:2].sum(axis=1), 1.0)


def random_chain(seed: int, n: int, density: float) -> sp.csr_matrix:
    rng = np.random.default_rng(seed)
    A = (rng.random((n, n)) < density).astype(float) * rng.random((n, n))
    A[np.arange(n), rng.integers(0, n, n)] += 0.1  # no empty rows
    A /= A.sum(axis=1, keepdims=True)
    return sp.csr_matrix(A)


@settings(max_examples=examples(60), deadline=None)
@given(seed=st.integers(0, 100_000), n=st.integers(1, 25), density=st.floats(0.02, 0.3))
def test_classes_and_domiciles_match_brute_force(seed, n, density):
    P = random_chain(seed, n, density)
    g = analyze(P)
    R = (P.toarray() > 0) | np.eye(n, dtype=bool)
    for _ in range(n):  # transitive closure by repeated squaring (fine at this size)
        R = R | (R.astype(int) @ R.astype(int) > 0)
    persistent = np.array([all(R[j, i] for j in range(n) if R[i, j]) for i in range(n)])
    assert ((g.attractor >= 0) == persistent).all()
    # same attractor <=> mutually reachable persistent cells
    for i in np.flatnonzero(persistent):
        same = np.flatnonzero(g.attractor == g.attractor[i])
        assert set(same) == {j for j in np.flatnonzero(persistent) if R[i, j]}
    # domiciles: attractors reachable from each cell
    for i in range(n):
        reach = {int(g.attractor[j]) for j in np.flatnonzero(R[i]) if persistent[j]}
        word = int(g.domiciles[i, 0])
        assert reach == {b for b in range(64) if word >> b & 1}
    # absorption rows sum to 1 and match a dense solve
    X = g.absorption.toarray()
    np.testing.assert_allclose(X.sum(axis=1), 1.0, atol=1e-9)
    T = np.flatnonzero(~persistent)
    if T.size:
        D = P.toarray()
        onehot = np.zeros((n, g.n_attractors))
        onehot[persistent, g.attractor[persistent]] = 1
        Xd = np.linalg.solve(np.eye(T.size) - D[np.ix_(T, T)], D[T][:, persistent] @ onehot[persistent])
        np.testing.assert_allclose(X[T], Xd, atol=1e-8)


def test_large_scc_goes_through_sparse_solve():
    # a 600-cell transient ring leaking to one sink: bigger than the dense limit
    n = 601
    edges = {i: {(i + 1) % 600: 0.6, (i - 1) % 600: 0.39, 600: 0.01} for i in range(600)}
    edges[600] = {600: 1.0}
    g = analyze(chain(n, edges))
    assert g.n_attractors == 1
    np.testing.assert_allclose(g.absorption.toarray()[:600, 0], 1.0)
    np.testing.assert_allclose(g.time_to_absorption[:600], 100.0, rtol=1e-9)


def test_two_sink_field_and_dataset():
    layer = fields.two_sinks()
    ch = build_chain(layer, dt=43200, rule="image", littoral=0)
    g = analyze(ch.P[0])
    assert g.n_attractors == 2
    assert sorted(t.label for t in g.transient_groups) == ["B(1)", "B(1,2)", "B(2)"]
    ds = groups_dataset(ch.grid, g)
    assert ds["kind"].shape == layer.shape
    assert set(np.unique(ds["kind"].values)) == {1, 2, 3}
    np.testing.assert_allclose(ds["absorption"].sum("attractor_index").values, 1.0)


def test_a_leaking_class_is_transient_and_its_cells_leave():
    # 0 -> 1 -> leaves; 2 <-> 3 closed; 4 -> 3 or leaves
    P = chain(5, {0: {1: 1.0}, 1: {1: 0.5}, 2: {3: 1.0}, 3: {2: 1.0}, 4: {3: 0.25}})
    exit = np.array([0.0, 0.5, 0.0, 0.0, 0.75])
    g = analyze(P, exit=exit)
    assert g.n_attractors == 1 and [g.label_of(c) for c in range(5)] == ["B(out)", "B(out)", "B_1", "B_1", "B(1,out)"]
    assert g.kind_of(0) == "domain" and g.kind_of(4) == "boundary"
    np.testing.assert_allclose(g.exit_probability, [1, 1, 0, 0, 0.75])
    np.testing.assert_allclose(g.absorption.toarray().ravel(), [0, 0, 1, 1, 0.25])
    # cell 1 leaves with probability 1/2 per step: 2 steps; cell 0 one more; cell 4, when it leaves, at once
    np.testing.assert_allclose(g.exit_time, [3, 2, np.nan, np.nan, 1])
    s = g.summary()
    assert s["leaving"]["cells_that_can_leave"] == 3 and s["leaving"]["cells_that_leave_surely"] == 2
    assert {t["label"]: t.get("leaves", False) for t in s["transient_groups"]} == {"B(out)": True, "B(1,out)": True}
    # open edges the water never reaches: nothing leaves, the classes are the closed chain's
    closed = analyze(chain(2, {0: {1: 1.0}, 1: {1: 1.0}}), exit=np.zeros(2))
    assert closed.n_attractors == 1 and not closed.exit_probability.any() and np.isnan(closed.exit_time).all()


@settings(max_examples=examples(60), deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 12), density=st.floats(0.1, 0.6))
# transient cells that cannot leave, whose dense exit probability is rounding noise (~1e-17, not 0):
# the exit time is undefined there, not the noise ratio m / a (3.0 for cell 7 of the first)
@example(seed=202, n=11, density=0.2)
@example(seed=163, n=9, density=0.1)
def test_leaving_matches_dense_linear_algebra(seed, n, density):
    rng = np.random.default_rng(seed)
    P = random_chain(seed, n, density).toarray()
    e = np.where(rng.random(n) < 0.3, rng.uniform(0.05, 0.8, n), 0.0)
    P = P * (1.0 - e)[:, None]
    g = analyze(sp.csr_matrix(P), exit=e)
    # reference: outside as state n, reachability by dense closure, absorption by dense solves
    A = np.zeros((n + 1, n + 1))
    A[:n, :n], A[:n, n], A[n, n] = P, e, 1.0
    reach = (A > 0) | np.eye(n + 1, dtype=bool)
    for _ in range(n + 1):
        reach = reach | ((reach.astype(int) @ reach.astype(int)) > 0)
    closed = np.array([all(reach[j, i] for j in np.flatnonzero(reach[i])) for i in range(n + 1)])
    assert (g.attractor >= 0).tolist() == closed[:n].tolist()
    leaves = reach[:n, n]
    assert all(g.transient_groups[g.group[c]].leaves == leaves[c] for c in range(n) if g.attractor[c] < 0)
    t = np.flatnonzero(~closed[:n])
    a = np.zeros(n)
    if t.size:
        M = np.eye(t.size) - P[np.ix_(t, t)]
        a[t] = np.linalg.solve(M, e[t])
        m = np.linalg.solve(M, a[t])
        np.testing.assert_allclose(g.exit_probability, a, atol=1e-9)
        # defined where the cell can leave (reachability, exact), not where the solve's a > 0
        with np.errstate(invalid="ignore", divide="ignore"):
            expect = np.where(leaves[t], m / a[t], np.nan)
        np.testing.assert_allclose(g.exit_time[t], expect, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.asarray(g.absorption.sum(axis=1)).ravel() + g.exit_probability, 1.0, atol=1e-9)


def test_open_uniform_drift_leaves_at_the_downstream_edge():
    layer = fields.uniform_drift(ny=6, nx=30, u=0.1)
    ch = build_chain(layer, dt=43200.0, r=0.8, littoral=0)  # 4.32 cells per step
    g = analyze(ch.P[0], exit=ch.exit_probability(0))
    assert g.n_attractors == 0 and np.allclose(g.exit_probability, 1.0)
    # about (distance to the edge) / (4.32 cells) steps, growing upstream
    far, near = ch.grid.id_map[3, 0], ch.grid.id_map[3, 27]
    assert 6.0 < g.exit_time[far] < 8.0 and g.exit_time[near] < 1.6
    closed = build_chain(layer, dt=43200.0, r=0.8, littoral=0, edges="closed")
    gc = analyze(closed.P[0], exit=closed.exit_probability(0))
    assert gc.n_attractors >= 1 and not gc.exit_probability.any()
