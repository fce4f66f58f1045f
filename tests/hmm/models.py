"""Small models, logs and comparisons shared by the HMM tests."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp

from driftloc.cellmap import Chain
from driftloc.cells import CellGrid
from driftloc.compass import SYMBOLS, move_direction
from driftloc.geo import LocalProjection
from driftloc.hmm import CompassHMM, Emission
from driftloc.log import CompassLog

#: a compass that never errs: a reading rules out every move of another symbol
PERFECT = Emission(q=1.0, p_idle=0.0, floor=0.0, q_idle=1.0)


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
        edges="closed",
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


def random_problem(seed: int, kind: str) -> tuple[CompassHMM, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed + 1000)
    ny, nx = [(1, 3), (2, 2), (1, 4), (2, 3)][seed % 4]
    chain = random_chain(seed, ny, nx, n_records=1 + seed % 3)
    T = int(rng.integers(1, 5))
    obs = rng.integers(0, 9, T).astype(np.int8)
    pi = rng.random(chain.n) * (rng.random(chain.n) < 0.7)
    pi[rng.integers(0, chain.n)] += 0.1
    return CompassHMM(chain, Emission(kind=kind, q=float(rng.uniform(0.3, 0.9)))), obs, pi


def eastward_line(n: int = 6) -> Chain:
    """1 x n cells, each moves one cell east (the last one stays)."""
    P = np.zeros((n, n))
    P[np.arange(n - 1), np.arange(1, n)] = 1.0
    P[n - 1, n - 1] = 1.0
    return make_chain(regular_grid(1, n), [P])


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


def simulate(chain: Chain, start: int, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A path drawn from the chain and its perfect compass readings."""
    rng = np.random.default_rng(seed)
    P = chain.P[0]
    x = [start]
    for _ in range(steps):
        row = P[x[-1]]
        x.append(int(rng.choice(row.indices, p=row.data)))
    path = np.array(x)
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
