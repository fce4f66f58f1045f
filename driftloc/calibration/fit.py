"""Maximum-likelihood ``r`` and ``q`` from logs with surfacing fixes.

The chain is rebuilt for every ``r`` of the grid; for every ``q`` the forward likelihood
``log p(readings, end fix)`` is summed over the fitted logs. A seeded share of the logs is held
back to report the likelihood and the error of the end fix before and after.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    from driftloc.cellmap import Chain
    from driftloc.layer import Layer
    from driftloc.log import CompassLog

#: the default grids of ``r`` and ``q`` and the share of logs held back (``driftloc calibrate``
#: and the service's calibration job)
R_GRID: tuple[float, ...] = (0.4, 0.6, 0.8, 0.95)
Q_GRID: tuple[float, ...] = (0.5, 0.6, 0.7, 0.8, 0.9)
HOLDOUT = 0.25


def chains_by_r(
    layer: Layer, dt: float, r_values: Sequence[float], chain_options: dict[str, Any] | None = None
) -> Iterator[tuple[float, Chain]]:
    """``(r, build_chain(layer, dt, r=r, **chain_options))`` for every ``r``, built one at a time."""
    from driftloc.cellmap import build_chain

    for r in r_values:
        yield float(r), build_chain(layer, dt, r=float(r), **(chain_options or {}))


@dataclass(frozen=True)
class LogFit:
    """Maximum-likelihood ``r`` and ``q`` from logs with surfacing fixes (:func:`calibrate_logs`).

    Attributes:
        r_values, q_values: the grid.
        log_likelihood: ``(len(r_values), len(q_values))`` float64 summed ``log p(readings, end
            fix)`` of the fitted logs (``-inf`` where a log is impossible).
        best_r, best_q: the grid point of highest likelihood.
        fitted, held_back: the log ids of each part.
        base_r, base_q: the parameters before (the model's ``r``, the ``q`` it was used with).
        held_loglik_before, held_loglik_after: mean log-likelihood per held-back log, before
            and after (NaN without held-back logs).
        held_final_km_before, held_final_km_after: median distance (km) of the held-back
            tracks' last point (localized without the end fix) to the end fix.
    """

    r_values: tuple[float, ...]
    q_values: tuple[float, ...]
    log_likelihood: NDArray[np.float64]
    best_r: float
    best_q: float
    fitted: tuple[str, ...]
    held_back: tuple[str, ...]
    base_r: float
    base_q: float
    held_loglik_before: float
    held_loglik_after: float
    held_final_km_before: float
    held_final_km_after: float


def log_likelihood(chain: Chain, log: CompassLog, q: float, end_sigma_km: float | None = None) -> float:
    """``log p(readings, end fix)`` of one log under ``chain`` and ``Emission(q=q)`` (forward
    likelihood, deterministic start, soft end fix of ``end_sigma_km``; ``-inf`` if impossible)."""
    from driftloc.errors import ImpossibleLogError
    from driftloc.hmm import Emission, end_log_weights, forward_backward, record_for_time, start_distribution

    if log.end is None:
        raise ValueError(f"log {log.log_id!r} has no end fix: calibration needs surfacing fixes")
    g = chain.grid
    pi = start_distribution(g, log.start.lon, log.start.lat, "deterministic")
    end = end_log_weights(g, log.end.lon, log.end.lat, "soft", sigma_km=end_sigma_km)
    try:
        post = forward_backward(
            chain,
            log.observations,
            pi,
            end_log=end,
            start_record=record_for_time(chain, log.start_time),
            emission=Emission(q=q),
        )
    except ImpossibleLogError:
        return float("-inf")
    return float(post.log_likelihood)


def final_miss_km(chain: Chain, log: CompassLog, q: float) -> float:
    """Distance in km from the last point of the track localized without the end fix to the end
    fix (NaN when the log is impossible)."""
    from driftloc.errors import ImpossibleLogError
    from driftloc.geo import haversine_m
    from driftloc.hmm import CompassHMM, Emission, LocalizeOptions, localize

    assert log.end is not None
    try:
        track = localize(CompassHMM(chain, Emission(q=q)), log, LocalizeOptions(end="ignore"))
    except ImpossibleLogError:
        return float("nan")
    return float(haversine_m(track.lon[-1], track.lat[-1], log.end.lon, log.end.lat)) / 1000.0


def split_logs(logs: Sequence[CompassLog], holdout: float, seed: int = 0) -> tuple[list[CompassLog], list[CompassLog]]:
    """A seeded random split into (fitted, held back): ``round(holdout * n)`` held back, at
    least one fitted."""
    if not 0.0 <= holdout < 1.0:
        raise ValueError(f"holdout must be in [0, 1), got {holdout}")
    n = len(logs)
    order = np.random.default_rng(seed).permutation(n)
    k = min(int(round(holdout * n)), n - 1)
    held = set(order[:k].tolist())
    return [lg for i, lg in enumerate(logs) if i not in held], [lg for i, lg in enumerate(logs) if i in held]


def unusable(compass_log: CompassLog, dt: float) -> str | None:
    """Why ``compass_log`` cannot calibrate a model of step ``dt`` seconds (``None``: it can).
    :func:`calibrate_logs`' likelihood is the sector emission's: it reads sector readings at the
    model's step, referenced to true north, of a log with a surfacing fix."""
    if compass_log.end is None:
        return "no surfacing fix"
    if compass_log.headings is not None:
        return "heading log"
    if compass_log.north_reference != "true":
        return "magnetic north"
    if abs(compass_log.interval_s - dt) > 1e-6 * dt:
        return "interval is not the model's step"
    return None


def calibrate_logs(
    layer: Layer,
    dt: float,
    logs: Sequence[CompassLog],
    *,
    base_chain: Chain,
    base_q: float = 0.8,
    r_values: Sequence[float] = R_GRID,
    q_values: Sequence[float] = Q_GRID,
    holdout: float = HOLDOUT,
    seed: int = 0,
    chain_options: dict[str, Any] | None = None,
) -> tuple[LogFit, Chain]:
    """Maximum-likelihood ``r`` (chain of ``layer`` rebuilt per ``r``) and ``q`` over the fitted
    share of ``logs`` (each must have an end fix); the held-back share scores the result against
    ``base_chain`` with ``base_q``. Returns the fit and the chain of the best ``r``."""
    if not logs:
        raise ValueError("calibration needs at least one log with a surfacing fix")
    refused = [(lg.log_id, why) for lg in logs if (why := unusable(lg, dt)) is not None]
    if refused:
        listed = ", ".join(f"{log_id} ({why})" for log_id, why in refused[:5])
        more = f" and {len(refused) - 5} more" if len(refused) > 5 else ""
        raise ValueError(f"{len(refused)} of {len(logs)} logs cannot calibrate: {listed}{more}")
    fit, held = split_logs(logs, holdout, seed)
    rs = tuple(float(r) for r in r_values)
    qs = tuple(float(q) for q in q_values)
    ll = np.full((len(rs), len(qs)), -np.inf, dtype=np.float64)
    best: tuple[float, Chain | None] = (-np.inf, None)
    for i, (_, chain) in enumerate(chains_by_r(layer, dt, rs, chain_options)):
        for j, q in enumerate(qs):
            ll[i, j] = sum(log_likelihood(chain, lg, q) for lg in fit)
        if ll[i].max() > best[0] or best[1] is None:
            best = (float(ll[i].max()), chain)
    bi, bj = np.unravel_index(int(np.argmax(ll)), ll.shape)
    chain_best = best[1]
    assert chain_best is not None
    r_hat, q_hat = rs[int(bi)], qs[int(bj)]
    nan = float("nan")

    def mean_ll(chain: Chain, q: float) -> float:
        return float(np.mean([log_likelihood(chain, lg, q) for lg in held])) if held else nan

    def miss(chain: Chain, q: float) -> float:
        return float(np.nanmedian([final_miss_km(chain, lg, q) for lg in held])) if held else nan

    result = LogFit(
        r_values=rs,
        q_values=qs,
        log_likelihood=ll,
        best_r=r_hat,
        best_q=q_hat,
        fitted=tuple(lg.log_id for lg in fit),
        held_back=tuple(lg.log_id for lg in held),
        base_r=float(base_chain.r),
        base_q=float(base_q),
        held_loglik_before=mean_ll(base_chain, base_q),
        held_loglik_after=mean_ll(chain_best, q_hat),
        held_final_km_before=miss(base_chain, base_q),
        held_final_km_after=miss(chain_best, q_hat),
    )
    return result, chain_best
