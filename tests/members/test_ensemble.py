"""Member chains (driftloc.members.ensemble): a frozen model's field rebuilt exactly, perturbed
members on the same cells, lagged ensembles from overlapping forecast cycles."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from driftloc.cellmap import Chain, build_chain
from driftloc.fields import uniform_drift
from driftloc.layer import Layer
from driftloc.members import (
    Members,
    Perturbation,
    chain_settings,
    ensemble_members,
    lagged_layers,
    layer_of_chain,
    members_of,
    perturbed_members_of_chain,
)


def test_layer_of_chain_rebuilds_the_chain_exactly(wcofs_chain: Chain) -> None:
    rebuilt = build_chain(layer_of_chain(wcofs_chain), **chain_settings(wcofs_chain))
    assert np.array_equal(rebuilt.grid.index, wcofs_chain.grid.index)
    assert abs(rebuilt.P[0] - wcofs_chain.P[0]).max() == 0.0
    assert np.array_equal(rebuilt.exit[0], wcofs_chain.exit[0])
    assert rebuilt.covers == wcofs_chain.covers


def test_perturbed_members_share_the_cells_and_differ(wcofs_chain: Chain) -> None:
    pert = Perturbation(0.1, 35.0)
    m = perturbed_members_of_chain(wcofs_chain, 3, pert, seed=7)
    assert m.k == 3 and m.source == "perturbed" and m.labels == ("control", "p01", "p02")
    assert m.chains[0] is wcofs_chain
    assert np.allclose(m.prior, 1 / 3)
    for c in m.chains[1:]:
        assert np.array_equal(c.grid.index, wcofs_chain.grid.index)
        # rms of the member's velocity change over the cells is the amplitude
        du, dv = c.u[0] - wcofs_chain.u[0], c.v[0] - wcofs_chain.v[0]
        assert np.sqrt(np.mean(du**2 + dv**2)) == pytest.approx(0.1, rel=1e-9)
        assert abs(c.P[0] - wcofs_chain.P[0]).max() > 0.1  # other moves
    again = perturbed_members_of_chain(wcofs_chain, 2, pert, seed=7)
    assert abs(again.chains[1].P[0] - m.chains[1].P[0]).max() == 0.0  # seeded
    assert m.summary()["perturbation"] == {"amplitude": 0.1, "length_km": 35.0, "correlation_h": None}


def test_members_must_share_cells_and_step() -> None:
    a = build_chain(uniform_drift(6, 8, u=0.1), dt=3600.0, littoral=0)
    b = build_chain(uniform_drift(6, 9, u=0.1), dt=3600.0, littoral=0)
    with pytest.raises(ValueError, match="other water cells"):
        members_of([a, b])
    with pytest.raises(ValueError, match="dt"):
        members_of([a, replace(a, dt=7200.0)])
    with pytest.raises(ValueError, match="prior"):
        Members(chains=(a, a), prior=np.array([1.0, -1.0]), source="ensemble", labels=("a", "b"))


def test_ensemble_members_from_layers() -> None:
    east = uniform_drift(6, 8, u=0.2)
    north = replace(east, u=np.zeros_like(east.u), v=np.full_like(east.v, 0.2))
    m = ensemble_members([east, north], dt=7200.0, littoral=0)
    assert m.k == 2 and m.n == 48
    assert m.chains[0].u[0].mean() == pytest.approx(0.2)
    assert m.chains[1].v[0].mean() == pytest.approx(0.2)


def _cycle(start_h: int, n: int, value: float, base: Layer) -> Layer:
    times = np.datetime64("2024-10-17T00:00", "s") + np.arange(start_h, start_h + n) * np.timedelta64(3600, "s")
    return replace(
        base, u=np.full((n, *base.shape), value), v=np.zeros((n, *base.shape)), times=times, source=f"c{value:g}"
    )


def test_lagged_layers_use_each_cycle_where_it_overlaps() -> None:
    base = uniform_drift(4, 5, u=0.0)
    old = _cycle(0, 6, 1.0, base)  # hours 0..5
    mid = _cycle(3, 6, 2.0, base)  # hours 3..8
    new = _cycle(6, 6, 3.0, base)  # hours 6..11
    members = lagged_layers([old, mid, new])
    assert [lay.source for lay in members] == ["lagged member: c3", "lagged member: c2", "lagged member: c1"]
    for lay in members:
        assert lay.times.size == 12
    by_hour = [lay.u[:, 0, 0] for lay in members]
    # the best time series (newest cycle holding each hour)
    assert by_hour[0].tolist() == [1, 1, 1, 2, 2, 2, 3, 3, 3, 3, 3, 3]
    # the middle cycle wherever it holds the hour
    assert by_hour[1].tolist() == [1, 1, 1, 2, 2, 2, 2, 2, 2, 3, 3, 3]
    assert by_hour[2].tolist() == [1, 1, 1, 1, 1, 1, 3, 3, 3, 3, 3, 3]
    with pytest.raises(ValueError, match="grid"):
        lagged_layers([old, _cycle(0, 2, 1.0, uniform_drift(3, 5, u=0.0))])
