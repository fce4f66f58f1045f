"""localize_members: the best member's track with the mixture's posterior; one member is
localize() itself."""

from __future__ import annotations

import json

import numpy as np
import pytest

from driftloc.analysis import Groups, analyze
from driftloc.cellmap import Chain
from driftloc.hmm import CompassHMM, LocalizeOptions, localize
from driftloc.members import Perturbation, members_of, perturbed_members_of_chain
from driftloc.members.localize import MemberModel, localize_members
from tests.hmm.models import make_log, simulate


@pytest.fixture(scope="module")
def wcofs(wcofs_chain: Chain) -> tuple[Chain, Groups, CompassHMM]:
    """The sample's default chain (open edges: the members decode with the outside state)."""
    return wcofs_chain, analyze(wcofs_chain.P[0], exit=wcofs_chain.exit_probability(0)), CompassHMM(wcofs_chain)


@pytest.fixture(scope="module")
def members(wcofs: tuple[Chain, Groups, CompassHMM]):
    chain, _, _ = wcofs
    return perturbed_members_of_chain(chain, 4, Perturbation(0.1, 35.0), seed=11)


def test_one_member_is_localize(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, groups, hmm = wcofs
    path, obs = simulate(chain, 900, 20, seed=2)
    log = make_log(chain, path, obs)
    opts = LocalizeOptions(region_cells=True)
    one = MemberModel.of(members_of([chain]), first=hmm)
    a, b = localize(hmm, log, opts, groups=groups), localize_members(one, log, opts, groups=groups)
    np.testing.assert_array_equal(a.cells, b.cells)
    assert b.log_likelihood == pytest.approx(a.log_likelihood, rel=1e-12)
    np.testing.assert_array_equal(a.credible.n_cells, b.credible.n_cells)
    np.testing.assert_allclose(a.credible.area_km2, b.credible.area_km2, rtol=1e-9)
    np.testing.assert_allclose(a.posterior, b.posterior, rtol=1e-5)
    assert a.regions is not None and b.regions is not None and a.regions.final == b.regions.final
    assert b.members is not None and b.members.weights.tolist() == [1.0]
    pa, pb = a.to_geojson()["properties"], b.to_geojson()["properties"]
    assert "members" not in pa and pb["members"]["best"] == 0


@pytest.mark.parametrize("switch", [None, 0.05])
def test_members_track(wcofs: tuple[Chain, Groups, CompassHMM], members, switch: float | None) -> None:
    chain, groups, hmm = wcofs
    path, obs = simulate(members.chains[2], 700, 30, seed=4)  # a drifter of member 2's currents
    log = make_log(members.chains[2], path, obs)
    model = MemberModel.of(members, first=hmm, switch=switch)
    tr = localize_members(model, log, LocalizeOptions(region_cells=True), groups=groups)
    assert tr.members is not None and tr.members.best == int(np.argmax(tr.members.weights))
    assert tr.members.weights.sum() == pytest.approx(1.0)
    alone = localize(CompassHMM(members.chains[tr.members.best], hmm.emission), log)
    np.testing.assert_array_equal(tr.cells, alone.cells)  # the best member's path
    assert tr.credible.cells is not None and len(tr.credible.cells) == tr.n_points
    assert np.all(tr.credible.n_cells == [r.size for r in tr.credible.cells])
    assert tr.lon[-1] == pytest.approx(log.end.lon)  # type: ignore[union-attr]
    json.dumps(tr.to_geojson())
