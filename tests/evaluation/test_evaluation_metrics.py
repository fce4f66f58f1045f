"""Track errors and the facts about a true track (displacement, moves off the chain)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driftloc.cellmap import build_chain
from driftloc.evaluation.metrics import displacement_km, off_support, track_errors
from driftloc.fields import two_sinks
from driftloc.geo import EARTH_RADIUS_M, haversine_m
from tests.support.hypothesis_profiles import examples

KM_PER_DEG = np.pi * EARTH_RADIUS_M / 180.0 / 1000.0  # great-circle km per degree


def test_track_errors_known_values():
    # points on the equator: 1 degree of longitude is KM_PER_DEG km
    true_lon = np.array([0.0, 1.0, 2.0, 3.0])
    est_lon = np.array([0.0, 1.0, 3.0, 5.0])
    lat = np.zeros(4)
    e = track_errors(true_lon, lat, est_lon, lat)
    assert e.final_km == pytest.approx(2 * KM_PER_DEG, rel=1e-12)
    assert e.summed_km == pytest.approx(3 * KM_PER_DEG, rel=1e-12)
    assert e.mean_km == pytest.approx(KM_PER_DEG, rel=1e-12)
    same = track_errors(true_lon, lat, true_lon, lat)
    assert same.final_km == same.summed_km == same.mean_km == 0.0
    with pytest.raises(ValueError):
        track_errors([0.0], [0.0], [0.0], [0.0])
    with pytest.raises(ValueError):
        track_errors(true_lon, lat, est_lon[:3], lat[:3])


def test_displacement_is_the_start_to_end_distance():
    lon = np.array([0.0, 5.0, -3.0, 2.0])
    lat = np.zeros(4)
    assert displacement_km(lon, lat) == pytest.approx(2 * KM_PER_DEG, rel=1e-12)


@pytest.fixture(scope="module")
def sinks_chain():
    return build_chain(two_sinks(15, 21, speed=0.1), dt=6000.0, littoral=0)


@settings(max_examples=examples(30), deadline=None)
@given(st.lists(st.integers(0, 10_000), min_size=1, max_size=25))
def test_off_support_counts_the_zero_probability_moves(sinks_chain, raw):
    """Against a loop over the moves, one dense lookup each."""
    cells = np.array(raw, dtype=np.int64) % sinks_chain.n
    P = sinks_chain.P[0].toarray()
    expected = 0.0 if cells.size < 2 else np.mean([P[a, b] <= 0 for a, b in zip(cells[:-1], cells[1:], strict=True)])
    assert off_support(sinks_chain, cells, 0) == pytest.approx(expected, abs=1e-12)


def test_track_errors_sum_the_distances_after_each_reading():
    rng = np.random.default_rng(3)
    tl, ta = rng.uniform(-125, -124, 9), rng.uniform(44, 46, 9)
    el, ea = rng.uniform(-125, -124, 9), rng.uniform(44, 46, 9)
    d = [float(haversine_m(el[i], ea[i], tl[i], ta[i])) / 1000 for i in range(9)]
    e = track_errors(tl, ta, el, ea)
    assert e.summed_km == pytest.approx(sum(d[1:]), rel=1e-12)
    assert e.final_km == pytest.approx(d[-1], rel=1e-12)
    assert e.mean_km == pytest.approx(sum(d[1:]) / 8, rel=1e-12)
