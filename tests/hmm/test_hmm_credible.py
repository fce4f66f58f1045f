"""Credible regions: the smallest set of cells holding a share of a marginal, and the kernels'
summaries (MAP cell, size, area) that must equal sorting every cell."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from driftloc.hmm import credible_region, credible_summary
from driftloc.hmm.kernels.credible import summarise
from tests.support.hypothesis_profiles import examples


@settings(max_examples=examples(50), deadline=None)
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


@settings(max_examples=examples(60), deadline=None)
@given(
    seed=st.integers(0, 10_000),
    level=st.floats(0.05, 1.0),
    shape=st.sampled_from(["exp", "lognormal", "sparse", "peaked", "flat", "ties", "few"]),
    n=st.sampled_from([5, 40, 2_000, 30_000]),
)
def test_credible_summary_equals_sorting(seed: int, level: float, shape: str, n: int) -> None:
    """The cut-and-sort summary gives the size of the fully sorted region, always."""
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


@settings(max_examples=examples(60), deadline=None)
@given(
    seed=st.integers(0, 10_000),
    level=st.sampled_from([0.05, 0.5, 0.9, 0.99, 1.0]),
    shape=st.sampled_from(["exp", "peaked", "ties", "few", "flat", "plateau"]),
    n=st.sampled_from([3, 33, 40, 300]),
    scaled=st.booleans(),
)
@example(seed=3, level=0.05, shape="ties", n=3, scaled=True)  # an all-zero window: scale 0 is no marginal's
def test_summarise_equals_sorting_in_a_window(seed: int, level: float, shape: str, n: int, scaled: bool) -> None:
    """The per-step summaries of a window of a row (picking the largest values one by one, or
    sorting when they do not reach the level) are those of sorting it: the MAP cell (lowest id
    among ties) and its value, the size of :func:`credible_region`, the area summed in that
    order (the same bits), and the row divided by the scale (the same bits)."""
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
    scaled = scaled and g[lo:hi].sum() > 0  # a scale is a marginal's sum: positive (the kernels pass 1 for 0)
    scale = float(rng.uniform(0.5, 3.0)) * g[lo:hi].sum() if scaled else 1.0
    if not scaled and g[lo:hi].sum() > 0:
        g = g / g[lo:hi].sum()
    area = rng.uniform(1.0, 20.0, n)
    row = g.copy()
    out = (np.zeros(1, np.int64), np.zeros(1), np.zeros(1, np.int64), np.zeros(1))
    top, pos = np.empty(n), np.empty(n, np.int64)
    summarise(0, row, lo, hi, scale, area, level, *out, top, pos)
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
