"""Forecast time: the steps a chain covers, which matrix serves a time, and whether a log fits.

A compass log's step ``t`` covers ``[start_time + t * dt, start_time + (t + 1) * dt)``. A
time-varying chain holds one transition matrix per *step* of its forecast, not per record: step
``k`` starts at ``s_k = r_0 + k * dt`` (``r_0`` the first record) and its flow map integrates
through the records inside ``[s_k, s_k + dt]``, interpolated linearly in time
(:func:`driftloc.flow.advect`). So a 12 h step over hourly records averages the tide the way the
water does, and time advances at the drifter's pace whatever the record spacing.

* :func:`step_starts` decides the steps a series of records can serve, or refuses it (no record
  times, too short for one step, or a gap longer than a step) with an error naming the source;
* :func:`window_weights` are the records' weights in the time integral of their linear
  interpolant over a window (also behind ROMS time means, :func:`driftloc.roms.time_mean`);
* :func:`step_mean_weights` are the weights of the records in a step's time mean (the chain's
  per-step velocity, e.g. for the ``"flow"`` emission);
* :func:`nearest_step` / :func:`schedule` give the matrix that serves a time: the one whose step
  start is nearest (a log that starts between two step starts is off by at most ``dt / 2``);
* :func:`check_validity` says whether a log lies inside the time a chain covers and, where it
  does not, either refuses it or holds the first / last matrix and says so (:class:`Validity`).

The time a chain *covers* is ``[s_0, s_last + dt)`` for a time-varying chain and ``[t, t +
validity)`` for a frozen one (one record, or a time mean, ``t`` its time, ``validity`` the
build's ``validity_s``: how long the frozen field is deemed to stand for the ocean). A log step is
inside when at least half of it lies inside the covered window: exactly the steps whose nearest
matrix is less than ``dt / 2`` away in time.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from driftloc.errors import LogError, RomsError

ValidityPolicy = Literal["hold", "refuse"]
#: what to do with log steps outside the time a chain covers (``"hold"`` is the default)
VALIDITY_POLICIES: tuple[str, ...] = ("hold", "refuse")

NAT = np.datetime64("NaT", "s")


def as_datetime64(when: Any) -> np.datetime64:
    """A time as ``datetime64[s]`` UTC (aware datetimes are converted, naive ones taken as UTC)."""
    if isinstance(when, datetime) and when.tzinfo is not None:
        when = when.astimezone(UTC).replace(tzinfo=None)
    return np.datetime64(when, "s")


def iso(t: np.datetime64) -> str | None:
    """ISO 8601 UTC string (``...Z``) of a ``datetime64``, ``None`` for ``NaT``."""
    if np.isnat(t):
        return None
    return str(np.datetime_as_string(np.datetime64(t, "s"), unit="s")) + "Z"


def _secs(t: NDArray[np.datetime64] | np.datetime64) -> NDArray[np.int64]:
    return np.asarray(t, dtype="datetime64[s]").astype(np.int64)


def step_starts(record_times: NDArray[np.datetime64], dt: float, source: str = "") -> NDArray[np.datetime64]:
    """Start times of the steps of ``dt`` seconds a series of records can serve.

    Steps start at the first record and follow each other every ``dt`` seconds while a step's
    end stays within the last record: ``floor((r_last - r_0) / dt)`` steps.

    Args:
        record_times: ``(n,)`` datetime64 of the records, strictly increasing.
        dt: step length in seconds (a whole number of seconds).
        source: the file(s) behind the records, for error messages.

    Returns:
        ``(M,)`` datetime64[s], ``M >= 1``.

    Raises:
        RomsError: the records carry no time, are not increasing, span less than one step, or
            two consecutive records are more than ``dt`` apart (a gap no step can bridge); the
            message names the source and what is missing.
    """
    times = np.asarray(record_times, dtype="datetime64[s]")
    what = source or "the records"
    if times.size == 0 or np.isnat(times).any():
        raise RomsError(what, "a time-varying model needs record times; the records carry none")
    step = int(round(dt))
    if step <= 0 or abs(step - dt) > 1e-6:
        raise RomsError(what, f"a time-varying model needs dt as a whole number of seconds, got {dt!r}")
    secs = _secs(times)
    gaps = np.diff(secs)
    if np.any(gaps <= 0):
        raise RomsError(what, "record times must be strictly increasing for a time-varying model")
    span = int(secs[-1] - secs[0])
    if span < step:
        raise RomsError(
            what,
            f"{times.size} record(s) from {iso(times[0])} to {iso(times[-1])} span {span / 3600:g} h, less "
            f"than one step of dt = {dt:g} s ({dt / 3600:g} h): a time-varying model needs records "
            f"until at least {iso(times[0] + np.timedelta64(step, 's'))}; freeze one record or a "
            f"--time-mean instead, or use a shorter dt",
        )
    wide = np.flatnonzero(gaps > step)
    if wide.size:
        k = int(wide[0])
        raise RomsError(
            what,
            f"records {iso(times[k])} and {iso(times[k + 1])} are {gaps[k] / 3600:g} h apart, more than "
            f"one step of dt = {dt:g} s ({dt / 3600:g} h): the forecast has a gap no step can bridge "
            f"({wide.size} such gap(s)); add the missing records or use dt >= {int(gaps.max())} s",
        )
    n = span // step
    return times[0] + (np.arange(n, dtype=np.int64) * step).astype("timedelta64[s]")


def window_weights(times_s: NDArray[np.float64], start_s: float, end_s: float) -> NDArray[np.float64]:
    """Weights (seconds) of records at increasing ``times_s`` in the integral over
    ``[start_s, end_s]`` of their piecewise-linear interpolant; they sum to ``end_s - start_s``
    when the records cover the window. Shape ``times_s.shape``."""
    t = np.asarray(times_s, dtype=np.float64)
    w = np.zeros(t.shape, dtype=np.float64)
    if t.size < 2:
        return w
    t0, t1 = t[:-1], t[1:]
    span = t1 - t0
    a = np.clip(t0, start_s, end_s)
    b = np.clip(t1, start_s, end_s)
    # on [t0, t1] the left record's hat is (t1 - t)/span, the right one's (t - t0)/span
    left = ((t1 - a) ** 2 - (t1 - b) ** 2) / (2 * span)
    right = ((b - t0) ** 2 - (a - t0) ** 2) / (2 * span)
    w[:-1] += left
    w[1:] += right
    return w


def step_mean_weights(record_times: NDArray[np.datetime64], start: np.datetime64, dt: float) -> NDArray[np.float64]:
    """``(n,)`` float64 weights (summing to 1) of the records in the time mean over ``[start,
    start + dt]`` of their linear interpolant in time (the exact integral of the hats)."""
    t = _secs(record_times).astype(np.float64)
    s = float(_secs(start))
    if t.size == 1:
        return np.ones(1, dtype=np.float64)
    w = window_weights(t, s, s + float(dt))
    total = float(w.sum())
    if not total > 0:
        raise ValueError(f"no record covers the step from {iso(np.datetime64(start, 's'))}")
    return w / total


def nearest_step(step_times: NDArray[np.datetime64], when: NDArray[np.datetime64] | np.datetime64) -> NDArray[np.int64]:
    """Index of the step whose start is nearest to each of ``when`` (ties to the earlier one).

    ``step_times`` increasing ``(M,)``; returns int64 of ``when``'s shape. One step, or steps
    without times, give 0."""
    st = np.asarray(step_times, dtype="datetime64[s]")
    w = np.asarray(when, dtype="datetime64[s]")
    if st.size <= 1 or np.isnat(st).any():
        return np.zeros(w.shape, dtype=np.int64)
    s = _secs(st)
    q = _secs(w)
    hi = np.clip(np.searchsorted(s, q, side="left"), 1, s.size - 1)
    lo = hi - 1
    return np.where(q - s[lo] <= s[hi] - q, lo, hi).astype(np.int64)


def schedule(step_times: NDArray[np.datetime64], dt: float, n_steps: int, first: int = 0) -> NDArray[np.int64]:
    """``(n_steps,)`` int64 index of the matrix serving each step of a log whose first step uses
    matrix ``first``: the step nearest to ``step_times[first] + t * dt``, the first / last one
    held outside the steps. Without step times: ``min(first + t, M - 1)``."""
    st = np.asarray(step_times, dtype="datetime64[s]")
    m = st.size
    if not 0 <= first < m:
        raise ValueError(f"start_record must be in [0, {m}), got {first}")
    t = np.arange(n_steps, dtype=np.int64)
    if m == 1:
        return np.zeros(n_steps, dtype=np.int64)
    if np.isnat(st).any():
        return np.minimum(first + t, m - 1)
    when = st[first] + (t * int(round(dt))).astype("timedelta64[s]")
    return nearest_step(st, when)


@dataclass(frozen=True)
class Validity:
    """Where a log lies against the time its chain covers.

    Attributes:
        covers: ISO ``(start, end)`` of the covered window, ``None`` when the chain has no times.
        log_span: ISO ``(start, end)`` of the log.
        held_from: ISO start of the first log step past the covered end: from there on the last
            matrix is held (``None``: the log ends inside).
        held_until: ISO end of the last log step before the covered start: until then the first
            matrix is used (``None``: the log starts inside).
        warning: one sentence saying what was held, ``None`` when nothing was.
    """

    covers: tuple[str, str] | None
    log_span: tuple[str, str]
    held_from: str | None = None
    held_until: str | None = None
    warning: str | None = None

    @property
    def inside(self) -> bool:
        return self.held_from is None and self.held_until is None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the ``validity`` property of a track)."""
        return {
            "covers": None if self.covers is None else list(self.covers),
            "log_span": list(self.log_span),
            "held_from": self.held_from,
            "held_until": self.held_until,
            "warning": self.warning,
        }


def check_validity(
    covers: tuple[np.datetime64, np.datetime64] | None,
    start_time: Any,
    n_steps: int,
    dt: float,
    policy: ValidityPolicy | str = "hold",
    what: str = "log",
) -> Validity:
    """Check that the ``n_steps`` steps of ``dt`` seconds from ``start_time`` lie inside
    ``covers`` (a step is inside when at least half of it is; see the module docs).

    ``policy="hold"``: steps past the end use the last matrix, steps before the start the first
    one, and :attr:`Validity.warning` says so. ``policy="refuse"``: raise instead.

    Raises:
        LogError: ``policy="refuse"`` and a step lies outside, naming the log, its span and the
            covered window; or an unknown ``policy``.
    """
    if policy not in VALIDITY_POLICIES:
        raise LogError(f"unknown validity policy {policy!r}; choose one of {VALIDITY_POLICIES}")
    step = np.timedelta64(int(round(dt)), "s")
    t0 = as_datetime64(start_time)
    t_end = t0 + n_steps * step
    span = (iso(t0) or "", iso(t_end) or "")
    if covers is None or np.isnat(covers[0]) or np.isnat(covers[1]):
        return Validity(covers=None, log_span=span)
    a, b = np.datetime64(covers[0], "s"), np.datetime64(covers[1], "s")
    starts = t0 + np.arange(n_steps, dtype=np.int64) * step
    half = np.timedelta64(int(round(dt / 2)), "s")
    late = starts + half > b  # more than half the step after the end
    early = starts + half < a  # more than half the step before the start
    window = (iso(a) or "", iso(b) or "")
    if not late.any() and not early.any():
        return Validity(covers=window, log_span=span)
    held_from = iso(starts[int(np.argmax(late))]) if late.any() else None
    held_until = iso(starts[int(np.flatnonzero(early)[-1])] + step) if early.any() else None
    facts, held = [], []
    if held_until is not None:
        facts.append(f"starts {span[0]}, before the model's first time {window[0]}")
        held.append(f"the first matrix is used until {held_until}")
    if held_from is not None:
        facts.append(f"runs until {span[1]}, past the model's end {window[1]}")
        held.append(f"the last matrix is held from {held_from}")
    fact = f"{what} " + " and ".join(facts)
    if policy == "refuse":
        raise LogError(
            f"{fact}: the model covers only {window[0]} .. {window[1]} (validity policy 'refuse'; "
            "'hold' would use the nearest matrix and say so)"
        )
    return Validity(
        covers=window,
        log_span=span,
        held_from=held_from,
        held_until=held_until,
        warning=f"{fact}; {' and '.join(held)}",
    )
