"""Heading logs, magnetic north and readings spanning several model steps, against a plain dense
reference built independently (scipy's von Mises, full N x N matrices, every path summed)."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import vonmises

from driftloc.compass import SYMBOLS, bearing_deg
from driftloc.declination import declination
from driftloc.hmm import Emission, LocalizeOptions, localize
from driftloc.hmm.headings import UNIFORM_FLOOR, sector_table
from driftloc.log import CompassLog
from tests.hmm.models import random_chain

T0 = datetime(2024, 10, 17, tzinfo=UTC)


def heading_log(chain: Any, readings: list[tuple[float, float]], n_steps: int, **extra: Any) -> CompassLog:
    """``readings`` = (hours after the start, degrees); the log spans ``n_steps`` model steps."""
    g = chain.grid
    d: dict[str, Any] = {
        "log_id": "h",
        "depth_m": 0,
        "start_time": T0.isoformat(),
        "end_time": (T0 + timedelta(seconds=n_steps * chain.dt)).isoformat(),
        "interval_s": chain.dt,
        "start": {"lat": float(g.lat[0]), "lon": float(g.lon[0])},
        "headings": [{"time": (T0 + timedelta(hours=h)).isoformat(), "deg": deg} for h, deg in readings],
        "north": "true",
    }
    d.update(extra)
    return CompassLog.model_validate(d)


def reference_heading_matrices(chain: Any, readings: list[tuple[float, float]], n_steps: int, sigma: float) -> np.ndarray:
    """``(T, N, N)`` log P + log(step emission), independently of driftloc's tables: each move's
    direction is its 1.5-degree bin's centre, a reading's density the floor-mixed von Mises, a
    step the mean of its readings' log-densities, a stay uniform, a step without readings 0."""
    g, n = chain.grid, chain.n
    src, dst = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    mu = (np.floor(bearing_deg(g.x[dst] - g.x[src], g.y[dst] - g.y[src]) / 1.5) + 0.5) * 1.5
    kappa = 1.0 / math.radians(sigma) ** 2
    P = chain.P[0].toarray()
    with np.errstate(divide="ignore"):
        logp = np.where(P > 0, np.log(P), -np.inf)
    out = np.empty((n_steps, n, n))
    for t in range(n_steps):
        mine = [deg for h, deg in readings if min(int(h * 3600 // chain.dt), n_steps - 1) == t]
        e = np.zeros((n, n))
        if mine:
            dens = [
                np.log((1 - UNIFORM_FLOOR) * vonmises.pdf(math.radians(deg), kappa, loc=np.deg2rad(mu))
                       + UNIFORM_FLOOR / (2 * math.pi))
                for deg in mine
            ]  # fmt: skip
            e = np.mean(dens, axis=0)
            e[src == dst] = -math.log(2 * math.pi)
        out[t] = logp + e
    return out


def dense_decode(M: np.ndarray, pi: np.ndarray) -> tuple[float, float, np.ndarray]:
    """``(best path log-probability, log-likelihood, a best path)`` of step matrices ``M``."""
    with np.errstate(divide="ignore"):
        la = np.log(pi / pi.sum())
    delta = la.copy()
    back = []
    for t in range(M.shape[0]):
        cand = delta[:, None] + M[t]
        back.append(np.argmax(cand, axis=0))
        delta = cand.max(axis=0)
        la = logsumexp(la[:, None] + M[t], axis=0)
    path = [int(np.argmax(delta))]
    for b in reversed(back):
        path.append(int(b[path[-1]]))
    return float(delta.max()), float(logsumexp(la)), np.array(path[::-1])


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("method", ["fused", "checkpointed"])
def test_heading_log_equals_the_dense_reference(seed: int, method: str) -> None:
    """Gaps (steps without readings), several readings in one step, a reading at the very end."""
    chain = random_chain(seed, 2, 3)
    rng = np.random.default_rng(seed)
    T = 4
    readings = [(0.2, float(rng.uniform(0, 360))), (0.7, float(rng.uniform(0, 360))), (0.9, 359.9)]
    readings += [(3.0 + 0.5 * rng.random(), float(rng.uniform(0, 360))), (4.0, float(rng.uniform(0, 360)))]
    # step 1 and 2 have no reading; step 0 has three, step 3 two (one at the end time)
    sigma = float(rng.uniform(5, 40))
    log = heading_log(chain, readings, T, compass_sigma_deg=sigma)
    pi = rng.random(chain.n) + 0.1
    track = localize(chain, log, LocalizeOptions(method=method), start_prob=pi)
    best, loglik, _ = dense_decode(reference_heading_matrices(chain, readings, T, sigma), pi)
    assert track.n_points == T + 1 and track.declination is None
    assert track.log_likelihood == pytest.approx(loglik, abs=1e-9)
    assert track.log_probability == pytest.approx(best, abs=1e-6)
    M = reference_heading_matrices(chain, readings, T, sigma)
    x = track.cells
    assert np.log(pi[x[0]] / pi.sum()) + sum(M[t, x[t], x[t + 1]] for t in range(T)) == pytest.approx(best, abs=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_sector_reading_over_two_model_steps(seed: int) -> None:
    """``interval_s = 2 dt``: each reading's sector emission at both steps it covers, raised to
    the power 1/2; the track has a point per model step."""
    chain = random_chain(seed, 2, 2)
    rng = np.random.default_rng(seed)
    obs = rng.integers(0, 9, 3)
    g = chain.grid
    log = CompassLog.model_validate(
        {"log_id": "k2", "depth_m": 0, "start_time": T0.isoformat(), "interval_s": 2 * chain.dt,
         "start": {"lat": float(g.lat[0]), "lon": float(g.lon[0])}, "compass": [SYMBOLS[o] for o in obs]}
    )  # fmt: skip
    pi = rng.random(chain.n) + 0.1
    emission = Emission()
    track = localize(chain, log, start_prob=pi)
    logq = np.log(emission.matrix())
    n = chain.n
    src, dst = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    sym = emission.edge_symbols(chain, 0, src.ravel(), dst.ravel()).reshape(n, n)
    P = chain.P[0].toarray()
    with np.errstate(divide="ignore"):
        M = np.stack([np.where(P > 0, np.log(P), -np.inf) + 0.5 * logq[sym, o] for o in np.repeat(obs, 2)])
    best, loglik, _ = dense_decode(M, pi)
    assert track.n_points == 2 * obs.size + 1
    assert np.all(np.diff(track.times) == np.timedelta64(int(chain.dt), "s"))
    assert track.log_likelihood == pytest.approx(loglik, abs=1e-9)
    assert track.log_probability == pytest.approx(best, abs=1e-6)


def test_sector_table_turns_by_the_declination() -> None:
    Q = Emission().matrix()
    np.testing.assert_array_equal(sector_table(Q, 0.0, 1), Q)
    turned = sector_table(Q, 45.0, 1)  # a magnetic N reads a true NE
    np.testing.assert_allclose(turned[:, 0], Q[:, 1])
    np.testing.assert_allclose(turned[:, 8], Q[:, 8])
    half = sector_table(Q, 22.5, 1)
    np.testing.assert_allclose(half[:, 0], 0.5 * (Q[:, 0] + Q[:, 1]))
    np.testing.assert_allclose(half.sum(axis=1), Q.sum(axis=1))


# ---------------------------------------------------------------------------------------------
# the real sample: magnetic north, the end fix, warnings
# ---------------------------------------------------------------------------------------------


def sample_heading_log(chain: Any, degs: list[float], north: str, end: dict[str, float] | None = None) -> CompassLog:
    d: dict[str, Any] = {
        "log_id": "sample-h",
        "depth_m": 0,
        "start_time": "2024-10-17T02:00:00Z",
        "end_time": (datetime(2024, 10, 17, 2, tzinfo=UTC) + timedelta(seconds=len(degs) * chain.dt)).isoformat(),
        "interval_s": chain.dt,
        "start": {"lat": 44.6, "lon": -124.4},
        "headings": [
            {"time": (datetime(2024, 10, 17, 2, tzinfo=UTC) + timedelta(seconds=(t + 0.5) * chain.dt)).isoformat(), "deg": d}
            for t, d in enumerate(degs)
        ],
        "north": north,
    }
    if end is not None:
        d["end"] = end
    return CompassLog.model_validate(d)


def test_magnetic_north_is_turned_by_the_wmm_declination(wcofs: Any) -> None:
    chain, _, hmm = wcofs
    degs = [300.0, 310.0, 295.0, 305.0, 290.0, 300.0, 315.0, 300.0]
    dec = declination(44.6, -124.4, datetime(2024, 10, 17, 2, tzinfo=UTC))
    true_log = sample_heading_log(chain, [(d + dec.deg) % 360 for d in degs], "true")
    magnetic = localize(hmm, sample_heading_log(chain, degs, "magnetic"))
    as_true = localize(hmm, true_log)
    unturned = localize(hmm, sample_heading_log(chain, degs, "true"))
    assert magnetic.declination is not None and magnetic.declination.deg == pytest.approx(dec.deg)
    assert magnetic.declination.model == "WMM-2020"
    assert magnetic.to_geojson()["properties"]["declination_deg"] == pytest.approx(dec.deg)
    np.testing.assert_array_equal(magnetic.cells, as_true.cells)
    assert magnetic.log_likelihood == pytest.approx(as_true.log_likelihood, abs=1e-6)
    assert not np.array_equal(magnetic.cells, unturned.cells)  # 15 degrees matter


def test_the_track_ends_at_the_end_fix_and_shrinks_toward_it(wcofs: Any) -> None:
    chain, _, hmm = wcofs
    degs = [180.0, 190.0, 200.0, 185.0]
    free = localize(hmm, sample_heading_log(chain, degs, "true"))
    g = chain.grid
    far = int(free.cells[-1])
    fix = {"lat": float(g.lat[far]) + 0.004, "lon": float(g.lon[far]) - 0.003, "accuracy_m": 10.0}
    # a reachable fix near, but not at, the free track's end
    track = localize(hmm, sample_heading_log(chain, degs, "true", fix))
    assert (track.lon[-1], track.lat[-1]) == (fix["lon"], fix["lat"])
    assert track.to_geojson()["geometry"]["coordinates"][-1] == [fix["lon"], fix["lat"]]
    assert track.credible.n_cells[-1] <= 2 < free.credible.n_cells[-1]
    assert track.credible.area_km2[-2] <= free.credible.area_km2[-2]
    assert track.warnings == () and track.end_fix is not None and track.end_fix.p_value is not None and track.end_fix.p_value > 1e-3


def test_an_unreachable_end_fix_warns_and_strict_mode_refuses(wcofs: Any) -> None:
    from driftloc.errors import FixError

    chain, _, hmm = wcofs
    g = chain.grid
    degs = [180.0, 180.0]
    far = int(np.argmax(np.hypot(g.x - g.x[0], g.y - g.y[0])))  # the far corner of the grid
    fix = {"lat": float(g.lat[far]), "lon": float(g.lon[far])}
    log = sample_heading_log(chain, degs, "true", fix)
    track = localize(hmm, log)
    assert len(track.warnings) == 1 and "unreachable" in track.warnings[0]
    assert (track.lon[-1], track.lat[-1]) == (fix["lon"], fix["lat"])
    assert track.to_geojson()["properties"]["warnings"] == list(track.warnings)
    with pytest.raises(FixError, match="unreachable"):
        localize(hmm, log, LocalizeOptions(strict=True))


def test_a_start_on_land_warns(wcofs: Any) -> None:
    chain, _, hmm = wcofs
    g = chain.grid
    east = int(np.argmax(g.lon))  # the water cell farthest east: 8 km east of it is off the model's water
    log = CompassLog.model_validate(
        {"log_id": "land", "depth_m": 0, "start_time": "2024-10-17T02:00:00Z", "interval_s": chain.dt,
         "start": {"lat": float(g.lat[east]), "lon": float(g.lon[east]) + 0.1}, "compass": ["N", "N"]}
    )  # fmt: skip
    track = localize(hmm, log)
    assert any("start fix" in w and "moved" in w for w in track.warnings)
    ok = localize(hmm, log.model_copy(update={"start": log.start.model_copy(update={"lon": float(g.lon[east])})}))
    assert ok.warnings == ()


def test_a_log_past_the_last_forecast_record_warns() -> None:
    from driftloc.errors import FixError

    chain = random_chain(3, 2, 2, n_records=3)
    g = chain.grid
    base = {"log_id": "t", "depth_m": 0, "start_time": "2024-01-01T00:00:00Z", "interval_s": chain.dt,
            "start": {"lat": float(g.lat[0]), "lon": float(g.lon[0])}}  # fmt: skip
    inside = localize(chain, CompassLog.model_validate(base | {"compass": ["N", "E", "S"]}))
    assert inside.warnings == ()
    past = CompassLog.model_validate(base | {"compass": ["N", "E", "S", "W", "N"]})
    # 3 hourly matrices cover 00:00 .. 03:00; the last matrix is held for the steps from 03:00
    assert localize(chain, past).warnings == (
        "log 't' runs until 2024-01-01T05:00:00Z, past the model's end 2024-01-01T03:00:00Z; "
        "the last matrix is held from 2024-01-01T03:00:00Z",
    )
    with pytest.raises(FixError, match="past the model's end"):
        localize(chain, past, LocalizeOptions(strict=True))
