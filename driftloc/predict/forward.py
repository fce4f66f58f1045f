"""Forward propagation of a drifter's probability through a model's chains, from a known start.

The start is a distribution ``p_0`` over the N water cells at time ``t_0`` (a surfacing fix
spread over its accuracy, :func:`fix_start`, or a localized track's final posterior) plus the
probability ``o_0`` of being outside the domain already. Step ``k`` (``k = 0, 1, ...``) maps the
distribution at ``t_0 + k dt`` to ``t_0 + (k + 1) dt`` with the chain's matrix for that time::

    p_{k+1} = P_{m_k}^T p_k,        o_{k+1} = o_k + exit_{m_k} . p_k

``m_k`` follows the forecast clock: the first step uses the matrix whose step start is nearest
``t_0`` (:meth:`~driftloc.cellmap.Chain.matrix_at`), later ones the matrix nearest their own time
(:meth:`~driftloc.cellmap.Chain.schedule`). Steps past the time the chain covers hold its last
matrix or are refused, by the same rule as a log's steps
(:func:`driftloc.timeline.check_validity`). The chain of a forecast series already takes every
time from the newest cycle that holds it (:mod:`driftloc.roms.series`). With open edges the
matrices are substochastic and ``o`` accumulates the mass that left: ``sum(p_k) + o_k = 1``.

A requested time between two step times ``t_0 + k dt <= t < t_0 + (k + 1) dt`` gets the mixture
``(1 - a) p_k + a p_{k+1}`` with ``a = (t - t_0 - k dt) / dt``: the drifter is somewhere on its
way from where it was at the one step to where it is at the next.

A model with several members (chains of the same grid and step, e.g. the forecast-error members)
gives the mixture of their predictions with the members' weights. Only sparse matrix-vector
products: a step costs one pass over each member's non-zeros.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from driftloc.cellmap import Chain
from driftloc.errors import LogError
from driftloc.hmm.fixes import start_distribution
from driftloc.hmm.surfacing import fix_radius_m, start_warning
from driftloc.log import GeoPoint
from driftloc.timeline import Validity, ValidityPolicy, as_datetime64, check_validity, iso


class PredictionTimeError(LogError):
    """A requested prediction time is before the start (the fix), or past what the validity
    policy allows."""


def as_time(when: Any) -> np.datetime64:
    """A time as ``datetime64[s]`` UTC: an ISO 8601 string (``Z`` or an offset; none is UTC), a
    datetime (naive is UTC) or a datetime64.

    Raises:
        PredictionTimeError: a string that is not an ISO 8601 time.
    """
    if isinstance(when, str):
        try:
            when = datetime.fromisoformat(when.strip().replace("z", "Z").replace("Z", "+00:00"))
        except ValueError:
            raise PredictionTimeError(f"not an ISO 8601 time: {when!r}") from None
    return as_datetime64(when)


@dataclass(frozen=True)
class Start:
    """Where the drifter is known to be.

    Attributes:
        time: datetime64[s] UTC of the start.
        probability: ``(N,)`` float64 over the water cells; with ``outside`` it sums to 1.
        outside: probability of having left the domain already (a track ending outside).
        label: what the start is (``"fix"``, ``"track <log_id>"``), for the output.
        lon, lat: the fix in degrees (``None`` for a posterior start).
        warnings: what the caller should know (a fix moved to water).
    """

    time: np.datetime64
    probability: NDArray[np.float64]
    outside: float = 0.0
    label: str = "fix"
    lon: float | None = None
    lat: float | None = None
    warnings: tuple[str, ...] = ()


def fix_start(chain: Chain, lat: float, lon: float, time: Any, accuracy_m: float | None = None) -> Start:
    """The start of a prediction from a GPS fix in degrees at ``time`` (ISO string, datetime or
    datetime64; UTC): uniform over the cells whose centre lies within ``accuracy_m`` metres
    (default half a cell) of the fix, and always its nearest water cell
    (:func:`driftloc.hmm.start_distribution`, ``"neighbourhood"``).

    Raises:
        LogError: the fix is on land or outside the grid, or ``accuracy_m`` is not positive.
    """
    if accuracy_m is not None and not (np.isfinite(accuracy_m) and accuracy_m > 0):
        raise LogError(f"the fix's accuracy must be a positive number of metres, got {accuracy_m}")
    grid = chain.grid
    fix = GeoPoint(lat=lat, lon=lon, accuracy_m=accuracy_m)
    p = start_distribution(grid, lon, lat, "neighbourhood", radius_km=fix_radius_m(grid, fix) / 1000.0)
    moved = start_warning(grid, fix)
    return Start(
        time=as_time(time),
        probability=p,
        label="fix",
        lon=float(lon),
        lat=float(lat),
        warnings=() if moved is None else (moved,),
    )


def posterior_start(probability: ArrayLike, time: Any, outside: float = 0.0, label: str = "posterior") -> Start:
    """The start of a prediction from a distribution over the cells (a localized track's final
    posterior marginal, ``(N,)``) and the probability of being outside; normalised together."""
    p = np.asarray(probability, dtype=np.float64).ravel()
    o = float(outside)
    if not (np.all(np.isfinite(p)) and (p >= 0).all() and np.isfinite(o) and o >= 0):
        raise LogError("a start distribution must be finite and non-negative")
    total = float(p.sum()) + o
    if not total > 0:
        raise LogError("a start distribution must have some mass")
    return Start(time=as_time(time), probability=p / total, outside=o / total, label=label)


@dataclass(frozen=True)
class Propagated:
    """The mixture over the members of the distribution at each requested time.

    Attributes:
        times: ``(R,)`` datetime64[s] requested times, in the order given.
        probability: ``(R, N)`` float64 over the water cells.
        outside: ``(R,)`` float64 probability of having left the domain.
        steps: ``(R,)`` float64 steps of ``dt`` from the start (fractional between steps).
        validity: the steps against the time the chains cover (held matrices).
    """

    times: NDArray[np.datetime64]
    probability: NDArray[np.float64]
    outside: NDArray[np.float64]
    steps: NDArray[np.float64]
    validity: Validity


def _members(chains: Chain | Sequence[Chain], weights: ArrayLike | None) -> tuple[list[Chain], NDArray[np.float64]]:
    members = [chains] if isinstance(chains, Chain) else list(chains)
    if not members:
        raise ValueError("a prediction needs at least one chain")
    w = np.ones(len(members)) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    if w.size != len(members) or not (np.all(np.isfinite(w)) and (w >= 0).all() and w.sum() > 0):
        raise ValueError(f"weights must be {len(members)} non-negative numbers with a positive sum, got {weights}")
    first = members[0]
    for c in members[1:]:
        if c.n != first.n or c.dt != first.dt:
            raise ValueError("the members of a prediction must share one grid and one time step")
    return members, w / w.sum()


def requested_steps(
    start: np.datetime64, times: Sequence[Any], dt: float
) -> tuple[NDArray[np.datetime64], NDArray[np.float64]]:
    """The requested times as datetime64[s] and their ``(R,)`` float64 steps of ``dt`` seconds
    from ``start``.

    Raises:
        PredictionTimeError: no time, or a time before the start.
    """
    if len(times) == 0:
        raise PredictionTimeError("give at least one time to predict at")
    when = np.array([as_time(t) for t in times], dtype="datetime64[s]")
    secs = (when - np.datetime64(start, "s")).astype(np.int64).astype(np.float64)
    early = np.flatnonzero(secs < 0)
    if early.size:
        raise PredictionTimeError(
            f"prediction time {iso(when[early[0]])} is before the start {iso(np.datetime64(start, 's'))}: "
            "a prediction runs forward from the last known position"
        )
    return when, secs / float(dt)


def propagate(
    chains: Chain | Sequence[Chain],
    start: Start,
    times: Sequence[Any],
    *,
    weights: ArrayLike | None = None,
    validity: ValidityPolicy | str = "hold",
) -> Propagated:
    """Propagate ``start`` through the chains to each of ``times`` (see the module docs).

    Args:
        chains: one chain, or the members of a model (same grid and ``dt``).
        start: the known start (:func:`fix_start`, :func:`posterior_start`).
        times: the times to predict at (ISO strings, datetimes or datetime64), each at or after
            ``start.time``.
        weights: the members' weights (default equal); normalised.
        validity: ``"hold"`` (default): past the time the chains cover the last matrix is held
            (``Propagated.validity`` says so); ``"refuse"``: raise.

    Raises:
        PredictionTimeError: a time before the start, or past the chains' time under
            ``validity="refuse"``.
    """
    members, w = _members(chains, weights)
    first = members[0]
    n = first.n
    p0 = np.asarray(start.probability, dtype=np.float64)
    if p0.shape != (n,):
        raise ValueError(f"the start distribution has {p0.size} values, the model {n} cells")
    when, steps = requested_steps(start.time, times, first.dt)
    n_steps = int(np.ceil(steps.max()))
    try:
        held = check_validity(first.covers, start.time, n_steps, first.dt, validity, what="prediction")
    except LogError as exc:
        raise PredictionTimeError(str(exc)) from exc
    lo = np.floor(steps).astype(np.int64)
    frac = steps - lo
    need = np.zeros(n_steps + 1, dtype=bool)  # steps whose distribution a requested time uses
    need[lo] = True
    need[np.minimum(lo + 1, n_steps)[frac > 0]] = True
    at_step: dict[int, tuple[NDArray[np.float64], float]] = {}
    for chain, weight in zip(members, w, strict=True):
        sched = chain.schedule(n_steps, chain.matrix_at(start.time)) if n_steps else np.zeros(0, np.int64)
        # the cells that leak (an edge band): a gather there, not a dot over every cell
        leaks = [(nz, e[nz]) for e in chain.exit for nz in (np.flatnonzero(e),)]
        p, out = p0.copy(), float(start.outside)
        for k in range(n_steps + 1):
            if need[k]:
                acc, acc_out = at_step.get(k, (np.zeros(n), 0.0))
                at_step[k] = (acc + weight * p, acc_out + weight * out)
            if k == n_steps:
                break
            m = int(sched[k])
            if leaks:
                nz, e = leaks[m]
                out += float(np.sum(e * p[nz]))
            p = chain.P[m].T @ p
    prob = np.empty((when.size, n), dtype=np.float64)
    outside = np.empty(when.size, dtype=np.float64)
    for r, (k, a) in enumerate(zip(lo, frac, strict=True)):
        pk, ok = at_step[int(k)]
        if a > 0:
            pn, on = at_step[int(k) + 1]
            prob[r] = (1.0 - a) * pk + a * pn
            outside[r] = (1.0 - a) * ok + a * on
        else:
            prob[r], outside[r] = pk, ok
    return Propagated(times=when, probability=prob, outside=outside, steps=steps, validity=held)
