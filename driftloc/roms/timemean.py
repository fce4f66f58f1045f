"""Time means of a layer's records over a window (e.g. 25 h, which removes most of the
semi-diurnal tide from hourly snapshots before a frozen field is mapped).

The mean is the time integral over the window ``[start, start + hours]`` of the field
interpolated linearly in time between records, divided by the window length: each record weighs
the integral of its piecewise-linear "hat" over the window. For evenly spaced records this is the
trapezoidal rule; irregular spacing is weighted by the time each record stands for.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from driftloc.errors import RomsError
from driftloc.layer import Layer
from driftloc.roms.times import TimeLike, as_datetime64, seconds
from driftloc.timeline import window_weights


def time_mean(layer: Layer, start: TimeLike | None, hours: float) -> Layer:
    """A one-record layer: the time mean of ``layer`` over ``hours`` from ``start`` (default: its
    first record). Its time is ``start``; ``attrs`` gain ``time_mean_start``/``time_mean_end``
    (ISO, UTC) and ``time_mean_records`` (how many records the window weighs).

    Raises:
        RomsError: ``hours`` is not positive, the records carry no time, or they do not cover
            the window (the message names the source and the records' span).
    """
    if not np.isfinite(hours) or hours <= 0:
        raise RomsError(layer.source, f"time-mean window must be a positive number of hours, got {hours!r}")
    times = layer.times
    if np.isnat(times).any():
        raise RomsError(layer.source, "records carry no time; a time mean needs record times")
    t0 = times[0] if start is None else as_datetime64(start)
    t1 = t0 + np.timedelta64(int(round(hours * 3600.0)), "s")
    if t0 < times[0] or t1 > times[-1]:
        raise RomsError(
            layer.source,
            f"a {hours:g} h mean from {t0} needs records until {t1}, but the records cover "
            f"{times[0]} .. {times[-1]} ({layer.n_records} record(s))",
        )
    w = window_weights(seconds(times).astype(np.float64), float(seconds(t0)), float(seconds(t1)))
    used = w > 0
    total = float(w[used].sum())
    u = np.tensordot(w[used], layer.u[used], axes=1) / total
    v = np.tensordot(w[used], layer.v[used], axes=1) / total
    window = {
        "time_mean_start": f"{np.datetime_as_string(t0)}Z",
        "time_mean_end": f"{np.datetime_as_string(t1)}Z",
        "time_mean_records": str(int(used.sum())),
    }
    return replace(
        layer, u=u[None], v=v[None], times=np.array([t0], dtype="datetime64[s]"), attrs={**layer.attrs, **window}
    )
