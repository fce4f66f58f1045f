"""Forward prediction against independent references: dense matrix powers and products on tiny
chains (frozen, time-varying with the last matrix held, leaking through open edges, several
members) and a Monte Carlo of walkers drawn from the chain; the regions against a brute-force
sort; the starts from a fix and from a track."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp

from driftloc.cellmap import Chain
from driftloc.predict import (
    PredictionTimeError,
    fix_start,
    posterior_start,
    predict,
    propagate,
    region_of,
    track_start,
)
from tests.hmm.models import random_chain

T0 = np.datetime64("2024-01-01T00:00:00", "s")
HOUR = np.timedelta64(3600, "s")  # the tiny chains' dt


def leaky(seed: int, n_records: int, ny: int = 3, nx: int = 3) -> Chain:
    """A random chain whose rows lose a random share (0 for some) through an open edge."""
    base = random_chain(seed, ny, nx, n_records=n_records, density=0.5)
    rng = np.random.default_rng(seed + 11)
    exits = tuple(np.where(rng.random(base.n) < 0.5, rng.uniform(0.02, 0.4, base.n), 0.0) for _ in base.P)
    mats = tuple(sp.csr_matrix(sp.diags(1.0 - e) @ P) for P, e in zip(base.P, exits, strict=True))
    return replace(base, P=mats, exit=exits, edges="open")


def dense_reference(chain: Chain, p0: np.ndarray, t0: np.datetime64, k: int) -> tuple[np.ndarray, float]:
    """The distribution after ``k`` steps by dense products, the matrix of each step chosen
    here by time (nearest step start, the first before the chain and the last after it)."""
    mats = [P.toarray() for P in chain.P]
    starts = chain.times.astype("datetime64[s]").astype(np.int64)
    p = p0.copy()
    for step in range(k):
        t = (t0 + step * HOUR).astype(np.int64)
        m = int(np.argmin(np.abs(starts - t)))
        p = p @ mats[m]
    return p, 1.0 - float(p.sum())


def test_frozen_chain_is_a_matrix_power():
    chain = random_chain(3, 3, 4)
    p0 = np.zeros(chain.n)
    p0[5] = 1.0
    start = posterior_start(p0, T0)
    times = [T0 + 0 * HOUR, T0 + 1 * HOUR, T0 + 7 * HOUR]
    run = propagate(chain, start, times)
    P = chain.P[0].toarray()
    for r, k in enumerate((0, 1, 7)):
        np.testing.assert_allclose(run.probability[r], p0 @ np.linalg.matrix_power(P, k), atol=1e-12)
    np.testing.assert_allclose(run.outside, 0.0, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_time_varying_leaking_chain_against_dense_products(seed):
    chain = leaky(seed, n_records=3)
    rng = np.random.default_rng(seed)
    p0 = rng.random(chain.n)
    p0 /= p0.sum()
    start = posterior_start(p0, T0)
    ks = [0, 2, 3, 6]  # 6 steps: past the 3 matrices, the last one held
    run = propagate(chain, start, [T0 + k * HOUR for k in ks])
    for r, k in enumerate(ks):
        want, out = dense_reference(chain, p0, T0, k)
        np.testing.assert_allclose(run.probability[r], want, atol=1e-12)
        assert run.outside[r] == pytest.approx(out, abs=1e-12)
    assert run.outside[-1] > 0.05  # the chain does leak
    assert run.validity.held_from is not None  # and the prediction says it held the last matrix


def test_start_between_step_starts_uses_the_nearest_matrix():
    chain = leaky(4, n_records=3)
    p0 = np.full(chain.n, 1.0 / chain.n)
    t0 = T0 + np.timedelta64(5400, "s")  # 1.5 h: the second matrix first (ties to the earlier one)
    run = propagate(chain, posterior_start(p0, t0), [t0 + 2 * HOUR])
    want, _ = dense_reference(chain, p0, t0, 2)
    np.testing.assert_allclose(run.probability[0], want, atol=1e-12)


def test_time_between_steps_is_the_linear_mixture():
    chain = leaky(5, n_records=2)
    p0 = np.zeros(chain.n)
    p0[0] = 1.0
    run = propagate(chain, posterior_start(p0, T0), [T0 + np.timedelta64(2 * 3600 + 900, "s")])
    a, oa = dense_reference(chain, p0, T0, 2)
    b, ob = dense_reference(chain, p0, T0, 3)
    np.testing.assert_allclose(run.probability[0], 0.75 * a + 0.25 * b, atol=1e-12)
    assert run.outside[0] == pytest.approx(0.75 * oa + 0.25 * ob, abs=1e-12)
    assert run.steps[0] == pytest.approx(2.25)


def test_members_mix_with_their_weights():
    c1, c2 = leaky(6, n_records=2), leaky(7, n_records=2)
    c2 = replace(c2, grid=c1.grid)
    p0 = np.zeros(c1.n)
    p0[4] = 1.0
    run = propagate([c1, c2], posterior_start(p0, T0), [T0 + 4 * HOUR], weights=[3.0, 1.0])
    a, oa = dense_reference(c1, p0, T0, 4)
    b, ob = dense_reference(c2, p0, T0, 4)
    np.testing.assert_allclose(run.probability[0], 0.75 * a + 0.25 * b, atol=1e-12)
    assert run.outside[0] == pytest.approx(0.75 * oa + 0.25 * ob, abs=1e-12)


def test_monte_carlo_of_the_chain_and_its_regions_coverage():
    """Walkers drawn step by step from the dense rows (leaving with the row deficit): their
    histogram matches the propagated distribution and the 90 % region holds 90 % of them."""
    chain = leaky(8, n_records=3, ny=4, nx=4)
    n = chain.n
    rng = np.random.default_rng(8)
    walkers = 40_000
    state = np.full(walkers, 6, dtype=np.int64)  # n = outside
    mats = [np.hstack([P.toarray(), chain.exit[k][:, None]]) for k, P in enumerate(chain.P)]
    mats = [np.vstack([m, np.eye(1, n + 1, n)]) for m in mats]
    steps = 5
    for k in range(steps):
        cum = np.cumsum(mats[min(k, 2)], axis=1)
        u = rng.random(walkers)
        state = (u[:, None] > cum[state]).sum(axis=1)
    hist = np.bincount(state, minlength=n + 1) / walkers
    p0 = np.zeros(n)
    p0[6] = 1.0
    fc = predict(chain, posterior_start(p0, T0), [T0 + steps * HOUR], polygons=False)
    pred = fc.predictions[0]
    expect = np.append(pred.probability, pred.outside)
    sigma = np.sqrt(expect * (1 - expect) / walkers)
    assert np.all(np.abs(hist - expect) <= 5 * sigma + 1e-9)
    for level in (0.5, 0.9):
        region = pred.region(level).cells
        states = np.where(region < 0, n, region)
        share = float(np.isin(state, states).mean())
        assert share >= level - 0.01


def test_region_is_the_smallest_set_by_brute_force():
    chain = random_chain(9, 3, 3)
    rng = np.random.default_rng(9)
    p = rng.random(chain.n) ** 3
    p = 0.8 * p / p.sum()
    outside = 0.2
    for level in (0.5, 0.9):
        region = region_of(chain.grid, p, outside, level)
        full = np.append(p, outside)
        order = np.argsort(-full)
        k = int(np.flatnonzero(np.cumsum(full[order]) >= level - 1e-12)[0]) + 1
        want = sorted(int(i) if i < chain.n else -1 for i in order[:k])
        assert sorted(region.cells.tolist()) == want
        inside = region.cells[region.cells >= 0]
        assert region.area_km2 == pytest.approx(float(chain.grid.area_m2[inside].sum()) / 1e6)


def test_times_before_the_start_and_past_the_model_under_refuse():
    chain = leaky(10, n_records=3)
    start = posterior_start(np.full(chain.n, 1.0 / chain.n), T0)
    with pytest.raises(PredictionTimeError, match="before the start"):
        propagate(chain, start, [T0 - HOUR])
    with pytest.raises(PredictionTimeError, match="refuse"):
        propagate(chain, start, [T0 + 10 * HOUR], validity="refuse")
    propagate(chain, start, [T0 + 3 * HOUR], validity="refuse")  # inside: fine
    with pytest.raises(PredictionTimeError, match="ISO 8601"):
        propagate(chain, start, ["tomorrow"])


def test_fix_start_spreads_over_the_accuracy(wcofs_chain):
    grid = wcofs_chain.grid
    i = grid.n // 2
    lat, lon = float(grid.lat[i]), float(grid.lon[i])
    narrow = fix_start(wcofs_chain, lat, lon, "2024-10-17T00:00:00Z")
    wide = fix_start(wcofs_chain, lat, lon, "2024-10-17T00:00:00Z", accuracy_m=6000.0)
    assert np.flatnonzero(narrow.probability).tolist() == [i]
    d = np.hypot(grid.x - grid.x[i], grid.y - grid.y[i])
    assert set(np.flatnonzero(wide.probability)) == set(np.flatnonzero(d <= 6000.0))
    assert wide.probability.sum() == pytest.approx(1.0)
    assert narrow.time == np.datetime64("2024-10-17T00:00:00", "s")


def test_prediction_on_the_sample(wcofs_model):
    chain = wcofs_model.chain
    grid = chain.grid
    i = grid.n // 2
    start = fix_start(chain, float(grid.lat[i]), float(grid.lon[i]), "2024-10-17T01:00:00Z", accuracy_m=2000.0)
    fc = predict(chain, start, ["2024-10-18T01:00:00Z", "2024-10-27T01:00:00Z"], metastable=wcofs_model.metastable)
    day1, day10 = fc.predictions
    assert day1.region(0.9).area_km2 < day10.region(0.9).area_km2  # the cloud spreads
    assert day1.region(0.5).area_km2 <= day1.region(0.9).area_km2
    for p in fc.predictions:
        assert p.probability.sum() + p.outside == pytest.approx(1.0)
        assert p.region(0.9).contains(p.most_likely_cell)
        assert p.region(0.9).polygon["type"] == "MultiPolygon"
    assert fc.warnings and "held" in fc.warnings[-1]  # 10 days past a 1-day model
    doc = fc.to_geojson()
    kinds = [f["properties"]["kind"] for f in doc["features"]]
    assert kinds.count("region") == 4 and kinds.count("most_likely") == 2


def test_track_start_from_a_track_geojson():
    feature = {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": [[-124.0, 44.0], [-124.1, 44.1]]},
        "properties": {
            "log_id": "d1",
            "datetimes": ["2024-01-01T00:00:00Z", "2024-01-01T01:00:00Z"],
            "cells": [0, 3],
            "credible_region_cells": [[0], [3, 4, -1]],
            "outside_probability": 0.1,
        },
    }
    start = track_start(feature, 9)
    assert start.time == np.datetime64("2024-01-01T01:00:00", "s")
    assert start.outside == pytest.approx(0.1)
    np.testing.assert_allclose(start.probability[[3, 4]], 0.45)
    assert start.probability.sum() == pytest.approx(0.9)
    with pytest.raises(ValueError, match="localized with another model"):
        track_start(feature, 4)
    with pytest.raises(ValueError, match="not a localized track"):
        track_start({"type": "Feature", "properties": {}}, 9)


def test_a_models_members_are_mixed_with_their_prior():
    from types import SimpleNamespace

    from driftloc.predict import model_members

    c1, c2 = leaky(11, n_records=1), leaky(12, n_records=1)
    plain = SimpleNamespace(chain=c1, members=None)
    assert model_members(plain) == ([c1], [1.0])
    mixed = SimpleNamespace(chain=c1, members=SimpleNamespace(chains=(c1, c2), prior=np.array([0.25, 0.75])))
    chains, weights = model_members(mixed)
    assert chains == [c1, c2] and weights == [0.25, 0.75]
