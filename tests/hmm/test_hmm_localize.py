"""localize() on the real sample: the track, its GeoJSON, end fixes, start options, time-varying
chains."""

from __future__ import annotations

import json
from datetime import timedelta

import numpy as np
import pytest

from driftloc.analysis import Groups
from driftloc.cellmap import Chain, build_chain
from driftloc.errors import LogError
from driftloc.hmm import CompassHMM, Emission, LocalizeOptions, end_log_weights, localize, path_log_probability
from driftloc.layer import Layer
from tests.hmm.models import make_log, simulate


def test_localize_track(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, groups, hmm = wcofs
    path, obs = simulate(chain, 900, 30, seed=1)
    log = make_log(chain, path, obs)
    tr = localize(hmm, log, groups=groups)
    T = obs.size
    assert tr.n_points == T + 1
    assert tr.times.dtype == np.dtype("datetime64[s]")
    assert tr.times[0] == np.datetime64("2024-10-17T01:00:00")
    assert tr.times[-1] - tr.times[0] == np.timedelta64(int(T * chain.dt), "s")
    assert tr.cells[0] == 900  # deterministic start
    np.testing.assert_array_equal(tr.lon, chain.grid.lon[tr.cells])
    np.testing.assert_array_equal(tr.lat, chain.grid.lat[tr.cells])
    assert np.all((tr.posterior > 0) & (tr.posterior <= 1 + 1e-9))
    assert tr.posterior[0] == pytest.approx(1.0)
    area = chain.grid.area_m2 / 1e6
    assert tr.credible.area_km2[0] == pytest.approx(area[900])
    assert np.all(tr.credible.area_km2 >= area.min() - 1e-9)
    assert np.all(tr.credible.n_cells >= 1)
    # the track's log-probability is the joint probability of its cells (with the soft end term)
    end = end_log_weights(chain.grid, log.end.lon, log.end.lat, "soft")  # type: ignore[union-attr]
    assert tr.log_probability == pytest.approx(
        path_log_probability(hmm, obs, np.eye(chain.n)[900], tr.cells, end_log=end), abs=1e-9
    )
    assert tr.log_likelihood >= tr.log_probability
    # regions and attractor probabilities
    assert tr.regions is not None and tr.regions.labels is not None and len(tr.regions.labels) == T + 1
    assert tr.regions.labels[5] == groups.label_of(int(tr.cells[5]))
    assert tr.regions.final == groups.label_of(int(tr.cells[-1]))
    assert tr.regions.absorption is not None and tr.regions.absorption.shape == (groups.n_attractors,)
    assert tr.regions.absorption.sum() == pytest.approx(1.0)
    assert tr.regions.attractors == tuple(f"B_{i + 1}" for i in range(groups.n_attractors))


def test_geojson(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, groups, hmm = wcofs
    path, obs = simulate(chain, 700, 12, seed=2)
    tr = localize(hmm, make_log(chain, path, obs), groups=groups)
    f = tr.to_geojson()
    text = json.dumps(f, allow_nan=False)  # strict JSON
    assert json.loads(text) == f
    assert f["type"] == "Feature" and f["geometry"]["type"] == "LineString"
    coords = f["geometry"]["coordinates"]
    assert len(coords) == tr.n_points
    assert coords[3] == [float(tr.lon[3]), float(tr.lat[3])]
    p = f["properties"]
    assert p["log_id"] == "test-log"
    assert p["datetimes"][0] == "2024-10-17T01:00:00Z"
    assert p["datetimes"][1] == "2024-10-17T13:00:00Z"
    for key in ("cells", "posterior", "credible_area_km2", "regions", "datetimes"):
        assert len(p[key]) == tr.n_points, key
    assert p["final_region"] == tr.regions.final
    assert p["absorption"] == pytest.approx(list(tr.regions.absorption))  # type: ignore[arg-type]
    assert p["log_probability"] == tr.log_probability
    # without groups the region fields are null
    plain = localize(hmm, make_log(chain, path, obs)).to_geojson()["properties"]
    assert plain["regions"] is None and plain["absorption"] is None


def test_hard_end_is_honoured(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, _, hmm = wcofs
    g = chain.grid
    path, obs = simulate(chain, 1000, 25, seed=4)
    log = make_log(chain, path, obs)
    assert log.end is not None
    ex, ey = g.projection.forward(log.end.lon, log.end.lat)
    for radius in (2.0, 6.0, 15.0):
        tr = localize(hmm, log, LocalizeOptions(end="hard", end_radius_km=radius))
        last = int(tr.cells[-1])
        assert np.hypot(g.x[last] - ex, g.y[last] - ey) <= radius * 1000.0 + 1e-6
    # a sharp soft fix also ends next to the true end, which is reachable
    tr = localize(hmm, log, LocalizeOptions(end="soft", end_sigma_km=0.3))
    assert tr.cells[-1] == path[-1]
    free = localize(hmm, log, LocalizeOptions(end="ignore"))
    assert free.log_probability >= tr.log_probability


def test_localize_options(wcofs: tuple[Chain, Groups, CompassHMM]) -> None:
    chain, _, hmm = wcofs
    path, obs = simulate(chain, 900, 10, seed=7)
    log = make_log(chain, path, obs, end=False)
    uni = localize(hmm, log, LocalizeOptions(start="uniform"))
    # the start is unknown: even after 10 readings the first position is spread over many cells
    assert uni.credible.area_km2[0] > 10 * chain.grid.area_m2.max() / 1e6
    ring = localize(hmm, log, LocalizeOptions(start="neighbourhood", start_radius_km=8.0))
    assert ring.n_points == 11
    vec = np.zeros(chain.n)
    vec[[899, 900]] = [0.25, 0.75]
    assert localize(hmm, log, start_prob=vec).cells[0] in (899, 900)
    with pytest.raises(LogError, match="43200 s step"):
        localize(hmm, make_log(chain, path, obs, interval=3600.0))
    with pytest.raises(ValueError, match="end mode"):
        localize(hmm, make_log(chain, path, obs), LocalizeOptions(end="maybe"))
    flow = localize(CompassHMM(chain, Emission(kind="flow")), log)
    assert flow.n_points == 11


def test_localize_time_varying_sample(wcofs_layer: Layer) -> None:
    chain = build_chain(wcofs_layer, dt=3600, r=0.8, time_varying=True)
    assert chain.time_varying and len(chain.P) == 3  # 1 h steps between the 4 hourly records
    path, obs = simulate(chain, 900, 6, seed=8)
    log = make_log(chain, path, obs)
    tr = localize(chain, log)
    # the log starts at the first step; a log starting two hours later starts at step 2 (both
    # run past the 3 h the records cover: the last matrix is held and the track says so)
    later = log.model_copy(update={"start_time": log.start_time + timedelta(hours=2)})
    tr2 = localize(chain, later)
    hmm = CompassHMM(chain)
    end = end_log_weights(chain.grid, log.end.lon, log.end.lat, "soft")  # type: ignore[union-attr]
    pi = np.eye(chain.n)[900]
    assert tr.validity is not None and tr.validity.held_from == "2024-10-17T04:00:00Z"
    for track, rec in ((tr, 0), (tr2, 2)):
        assert track.outside is not None and not track.outside.mask.any()
        assert track.log_probability == pytest.approx(
            path_log_probability(hmm, obs, pi, track.cells, end_log=end, start_record=rec), abs=1e-9
        )
