"""The track carries its credible regions (cell ids per step), checked against the reference
decoder's marginals."""

from __future__ import annotations

import json

import numpy as np

from driftloc.analysis import Groups
from driftloc.cellmap import Chain
from driftloc.hmm import CompassHMM, LocalizeOptions, localize, start_distribution
from tests.hmm import reference
from tests.hmm.models import make_log, simulate


def test_track_regions_are_the_smallest_sets_holding_the_level(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, groups, hmm = wcofs
    path, obs = simulate(chain, 900, 12, seed=4)
    log = make_log(chain, path, obs).model_copy(update={"end": None})
    tr = localize(hmm, log, LocalizeOptions(region_cells=True), groups=groups)
    assert tr.credible.cells is not None and len(tr.credible.cells) == obs.size + 1
    pi = start_distribution(chain.grid, log.start.lon, log.start.lat, "deterministic")
    _, marg = reference.forward_backward(chain, hmm.emission, obs, pi)
    for t, region in enumerate(tr.credible.cells):
        assert region.size == tr.credible.n_cells[t]
        assert np.unique(region).size == region.size
        mass = marg[t][region].sum()
        assert mass >= 0.9 - 1e-6  # holds the level ...
        # ... and is the smallest such set: without its least likely cell it would not
        assert mass - marg[t][region].min() < 0.9 + 1e-9
    props = tr.to_geojson()["properties"]
    assert props["credible_region_cells"] == [[int(c) for c in r] for r in tr.credible.cells]
    json.dumps(props)
    assert localize(hmm, log).credible.cells is None  # off by default (cost)
    assert "credible_region_cells" not in localize(hmm, log).to_geojson()["properties"]
