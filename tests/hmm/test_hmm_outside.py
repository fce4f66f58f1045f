"""The absorbing "left the domain" state of an open chain: localize against a brute-force HMM
with one explicit outside state, and a drifter carried out through an open edge."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from driftloc.cellmap import Chain, build_chain
from driftloc.compass import N_SYMBOLS, move_direction
from driftloc.fields import regular_layer
from driftloc.hmm import CompassHMM, Emission, LocalizeOptions, end_log_weights, localize
from driftloc.outside import with_outside
from tests.hmm.models import random_chain, tiny_log
from tests.support.hypothesis_profiles import examples


def leaky(seed: int, ny: int, nx: int, n_records: int) -> Chain:
    """A random chain whose rows lose a random share (0 for some) through an open edge."""
    base = random_chain(seed, ny, nx, n_records=n_records, density=0.5)
    rng = np.random.default_rng(seed + 7)
    exits = tuple(np.where(rng.random(base.n) < 0.6, rng.uniform(0.05, 0.9, base.n), 0.0) for _ in base.P)
    mats = tuple(sp.csr_matrix(sp.diags(1.0 - e) @ P) for P, e in zip(base.P, exits, strict=True))
    return replace(base, P=mats, exit=exits, edges="open")


def brute_force(chain: Chain, em: Emission, obs, pi, end):
    """Every path over the N cells plus one outside state (index N): the likelihood, the best
    path and its log-probability, the posterior of being outside at the end."""
    n, T = chain.n, len(obs)
    Q = em.matrix()
    out = n
    flow = [em.state_symbols(chain, k) for k in range(len(chain.P))]
    dense = [P.toarray() for P in chain.P]
    total, outside, best, best_path = 0.0, 0.0, -np.inf, None
    for path in itertools.product(range(n + 1), repeat=T + 1):
        if path[0] == out or pi[path[0]] == 0:
            continue
        lp = np.log(pi[path[0]])
        for t in range(T):
            k = min(t, len(dense) - 1)
            a, b = path[t], path[t + 1]
            if a == out:
                p, q = (1.0 if b == out else 0.0), 1.0 / N_SYMBOLS
            else:
                p = chain.exit[k][a] if b == out else dense[k][a, b]
                if em.kind == "move":
                    q = 1.0 / N_SYMBOLS if b == out else Q[move_direction(chain.grid, [a], [b])[0], obs[t]]
                else:
                    q = Q[flow[k][a], obs[t]]
            if p == 0:
                lp = -np.inf
                break
            lp += np.log(p) + np.log(q)
        if end is not None and np.isfinite(lp):
            lp += -np.inf if path[-1] == out else end[path[-1]]
        if not np.isfinite(lp):
            continue
        total += np.exp(lp)
        if path[-1] == out:
            outside += np.exp(lp)
        if lp > best:
            best, best_path = lp, path
    cells = np.array([-1 if c == out else c for c in best_path])
    return np.log(total), best, cells, outside / total


@settings(max_examples=examples(30), deadline=None)
@given(seed=st.integers(0, 5000), kind=st.sampled_from(["move", "flow"]), with_end=st.booleans())
def test_localize_equals_one_explicit_outside_state(seed: int, kind: str, with_end: bool) -> None:
    rng = np.random.default_rng(seed)
    ny, nx = [(1, 3), (2, 2), (1, 4)][seed % 3]
    chain = leaky(seed, ny, nx, n_records=1 + seed % 2)
    em = Emission(kind=kind, q=float(rng.uniform(0.4, 0.9)))
    T = int(rng.integers(1, 4))
    obs = rng.integers(0, 9, T).astype(np.int8)
    start = int(rng.integers(0, chain.n))
    end_cell = int(rng.integers(0, chain.n)) if with_end else None
    log = tiny_log(chain, obs, start_cell=start, end_cell=end_cell)
    pi = np.eye(chain.n)[start]
    end = end_log_weights(chain.grid, log.end.lon, log.end.lat, "soft") if log.end is not None else None
    ll, lp, cells, p_out = brute_force(chain, em, obs, pi, end)
    for method in ("fused", "checkpointed"):
        track = localize(CompassHMM(chain, em), log, LocalizeOptions(method=method, end="soft"), start_prob=pi)
        assert track.log_likelihood == pytest.approx(ll, rel=1e-9, abs=1e-9)
        assert track.log_probability == pytest.approx(lp, rel=1e-9, abs=1e-9)
        np.testing.assert_array_equal(track.cells, cells)
        assert track.outside is not None
        np.testing.assert_array_equal(track.outside.mask, cells < 0)
        assert track.outside.probability == pytest.approx(p_out, rel=1e-9, abs=1e-12)
        if with_end:
            assert not track.outside.mask[-1]


def test_ghost_ring_is_one_absorbing_state() -> None:
    chain = leaky(3, 2, 3, n_records=2)
    wo = with_outside(chain)
    for k, A in enumerate(wo.chain.P):
        np.testing.assert_allclose(np.asarray(A.sum(axis=1)).ravel(), 1.0, atol=1e-12)
        # the water block is the chain's own matrix, each cell's exit goes to exactly one ghost
        np.testing.assert_array_equal(A[wo.state_of][:, wo.state_of].toarray(), chain.P[k].toarray())
        to_ghosts = A[wo.state_of][:, np.flatnonzero(wo.ghost)]
        np.testing.assert_allclose(np.asarray(to_ghosts.sum(axis=1)).ravel(), chain.exit[k], atol=1e-15)
        assert np.all(np.diff(to_ghosts.indptr) <= 1)
        ghosts = np.flatnonzero(wo.ghost)
        np.testing.assert_array_equal(A[ghosts][:, ghosts].toarray(), np.eye(ghosts.size))
    assert with_outside(replace(chain, P=random_chain(3, 2, 3).P, exit=())).ghost.sum() == 0


EAST = 0.1  # m/s: 4.32 cells per 12 h step


def eastward(land: np.ndarray | None = None):
    ny, nx = 9, 40
    return regular_layer(np.full((ny, nx), EAST), np.zeros((ny, nx)), 1000.0, land=land)


def test_a_drifter_carried_out_through_an_open_edge_ends_outside() -> None:
    chain = build_chain(eastward(), dt=43200.0, littoral=0)
    start = int(chain.grid.id_map[4, 24])  # 15 cells from the east edge: out during the 4th step
    obs = np.full(6, 2, dtype=np.int8)  # E E E E E E
    track = localize(chain, tiny_log(chain, obs, start_cell=start))
    assert track.outside is not None and track.outside.mask.tolist() == [False] * 4 + [True] * 3
    assert track.outside.left_at == np.datetime64("2024-01-03T00:00:00")
    assert track.cells.tolist()[4:] == [-1, -1, -1] and track.outside.probability > 0.99
    # outside points sit one cell beyond the eastern edge, where the drifter left
    assert np.all(track.lon[4:] > chain.grid.lon.max())
    props = track.to_geojson()["properties"]
    assert props["left_domain_at"] == "2024-01-03T00:00:00Z" and props["outside"][-1] is True
    assert props["outside_probability"] == pytest.approx(track.outside.probability)
    # the same drift in a wall-bounded basin stays inside (against the eastern wall)
    land = np.zeros((9, 40), dtype=bool)
    land[0, :] = land[-1, :] = land[:, 0] = land[:, -1] = True
    basin = build_chain(eastward(land), dt=43200.0, littoral=0)
    inside = localize(basin, tiny_log(basin, obs, start_cell=int(basin.grid.id_map[4, 24])))
    assert inside.outside is not None and not inside.outside.mask.any()
    assert inside.outside.left_at is None and inside.outside.probability == 0.0
    assert basin.grid.ix[inside.cells[-1]] == 38
