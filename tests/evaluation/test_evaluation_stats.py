"""Paired comparisons and the bootstrap interval."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driftloc.evaluation.stats import Comparison, bootstrap_interval, coverage_interval, median, win_rate
from tests.support.hypothesis_profiles import examples


def test_comparison_is_paired():
    a = np.array([1.0, 2.0, 3.0, 10.0])
    b = np.array([2.0, 2.0, 5.0, 4.0])
    c = Comparison.of(a, b)
    assert c.n == 4 and c.median_a == 2.5 and c.median_b == 3.0
    assert c.win_rate == pytest.approx((1 + 0.5 + 1 + 0) / 4)
    assert c.reduction == pytest.approx(1 - 2.5 / 3.0)
    assert c.median_difference == pytest.approx(np.median(a - b))
    with pytest.raises(ValueError, match="equal runs"):
        Comparison.of(a, b[:3])
    empty = Comparison.of(np.array([]), np.array([]))
    assert empty.n == 0 and np.isnan(empty.median_a) and np.isnan(empty.win_rate)


@settings(max_examples=examples(50), deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 5)), min_size=1, max_size=30))
def test_win_rate_counts_ties_half(pairs):
    a = np.array([p[0] for p in pairs], dtype=np.float64)
    b = np.array([p[1] for p in pairs], dtype=np.float64)
    expected = sum(1.0 if x < y else 0.5 if x == y else 0.0 for x, y in pairs) / len(pairs)
    assert win_rate(a, b) == pytest.approx(expected, abs=1e-12)


def test_bootstrap_interval_is_seeded_and_brackets_the_median():
    v = np.random.default_rng(0).exponential(5.0, size=60)
    lo, hi = bootstrap_interval(v)
    assert (lo, hi) == bootstrap_interval(v)
    assert lo < np.median(v) < hi
    assert v.min() <= lo and hi <= v.max()
    assert bootstrap_interval(v, seed=1) != (lo, hi)
    # a wider level gives a wider interval; constant values give a point
    lo99, hi99 = bootstrap_interval(v, level=0.99)
    assert lo99 <= lo and hi <= hi99 and (hi99 - lo99) > (hi - lo)
    assert bootstrap_interval(np.full(7, 3.0)) == (3.0, 3.0)
    assert all(np.isnan(bootstrap_interval(np.array([]))))
    assert np.isnan(median(np.array([])))


def test_bootstrap_interval_matches_resampling_by_hand():
    """The percentiles of the medians of resamples drawn with the same generator, one by one."""
    v = np.random.default_rng(5).normal(size=25)
    rng = np.random.default_rng(11)
    idx = rng.integers(0, v.size, size=(300, v.size))
    meds = sorted(float(np.median([v[i] for i in row])) for row in idx)
    lo, hi = bootstrap_interval(v, level=0.8, resamples=300, seed=11)
    assert lo == pytest.approx(np.percentile(meds, 10), abs=1e-12)
    assert hi == pytest.approx(np.percentile(meds, 90), abs=1e-12)


def test_coverage_interval_resamples_drifters_as_a_loop_would():
    """The vectorised bootstrap against a plain loop over the same resampled drifters."""
    rng = np.random.default_rng(4)
    shares = rng.uniform(0, 1, 12)
    steps = rng.integers(5, 60, 12).astype(float)
    lo, hi = coverage_interval(shares, steps, resamples=500, seed=3)
    draws = np.random.default_rng(3).integers(0, 12, size=(500, 12))
    pooled = []
    for row in draws:
        num = sum(shares[i] * steps[i] for i in row)
        pooled.append(num / sum(steps[i] for i in row))
    want = np.percentile(pooled, [5, 95])
    assert (lo, hi) == pytest.approx(tuple(want), rel=1e-12)
    point = float((shares * steps).sum() / steps.sum())
    assert lo <= point <= hi
    assert coverage_interval([0.9] * 5, [10] * 5) == pytest.approx((0.9, 0.9))
    assert all(np.isnan(coverage_interval([], [])))
    with pytest.raises(ValueError, match="equal shapes"):
        coverage_interval([0.5], [1, 2])
