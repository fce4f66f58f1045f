"""Units of velocities and of the grid angle, as declared by a variable's ``units`` attribute.

Velocities are converted to m/s (``m s-1``, ``meter second-1``, ``m/s``, ``cm s-1``,
``centimeters per second``, ``mm/s``, ``km/h``, ``knots`` ...). A velocity without ``units`` is
taken as m/s, the ROMS convention (the reader's 20 m/s sanity check catches undeclared cm/s).
The grid ``angle`` is converted to radians (``radians`` or ``degrees``); without ``units`` it is
radians, unless its values exceed 2 pi, which radians cannot.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from driftloc.errors import RomsError

_LENGTH_M = {
    **dict.fromkeys(("m", "meter", "meters", "metre", "metres"), 1.0),
    **dict.fromkeys(("cm", "centimeter", "centimeters", "centimetre", "centimetres"), 0.01),
    **dict.fromkeys(("mm", "millimeter", "millimeters", "millimetre", "millimetres"), 0.001),
    **dict.fromkeys(("km", "kilometer", "kilometers", "kilometre", "kilometres"), 1000.0),
}
_TIME_S = {
    **dict.fromkeys(("s", "sec", "secs", "second", "seconds"), 1.0),
    **dict.fromkeys(("min", "mins", "minute", "minutes"), 60.0),
    **dict.fromkeys(("h", "hr", "hrs", "hour", "hours"), 3600.0),
    **dict.fromkeys(("d", "day", "days"), 86400.0),
}
_KNOT_MS = 1852.0 / 3600.0
_PER = re.compile(r"^([a-z]+)\s*(?:/|\bper\b)\s*([a-z]+)$")  # m/s, meters per second
_NEG = re.compile(r"^([a-z]+)[\s.*]+([a-z]+)\s*(?:\^|\*\*)?\s*-1$")  # m s-1, cm.s^-1, meter second-1
_ANGLE_RAD = {
    **dict.fromkeys(("radian", "radians", "rad"), 1.0),
    **dict.fromkeys(("degree", "degrees", "deg", "arc_degree"), np.pi / 180.0),
}


def velocity_factor(var: xr.DataArray, source: object) -> float:
    """The factor that turns ``var``'s values into m/s, from its ``units`` attribute."""
    raw = var.attrs.get("units")
    if raw is None or not str(raw).strip():
        return 1.0
    text = re.sub(r"\s+", " ", str(raw).strip().lower())
    if text in ("knot", "knots", "kt", "kts"):
        return _KNOT_MS
    for pattern in (_PER, _NEG):
        m = pattern.match(text)
        if m is not None and m.group(1) in _LENGTH_M and m.group(2) in _TIME_S:
            return _LENGTH_M[m.group(1)] / _TIME_S[m.group(2)]
    raise RomsError(
        source,
        f"velocity {var.name!r} has units {raw!r}; expected a speed such as 'm s-1', 'm/s', 'cm s-1' or 'knots'",
    )


def angle_radians(var: xr.DataArray, source: object) -> NDArray[np.float64]:
    """The grid angle (between the xi axis and east) in radians, ``var``'s shape; NaN read as 0."""
    values = np.nan_to_num(np.asarray(var.values, dtype=np.float64))
    raw = var.attrs.get("units")
    if raw is None or not str(raw).strip():
        if np.abs(values).max(initial=0.0) > 2 * np.pi + 1e-9:
            warnings.warn(
                f"{source}: {var.name!r} has no units and values up to {np.abs(values).max():.4g}, "
                "beyond 2 pi: read as degrees",
                stacklevel=4,
            )
            return np.deg2rad(values)
        return values
    text = str(raw).strip().lower()
    if text not in _ANGLE_RAD:
        raise RomsError(source, f"{var.name!r} has units {raw!r}; expected 'radians' or 'degrees'")
    return values * _ANGLE_RAD[text]


def length_factor(var: xr.DataArray, source: object) -> float:
    """The factor that turns ``var``'s values into metres (``m``, ``km``, ``meters`` ...); a
    length without ``units`` is taken as metres."""
    raw = var.attrs.get("units")
    if raw is None or not str(raw).strip():
        return 1.0
    text = str(raw).strip().lower()
    if text in _LENGTH_M:
        return _LENGTH_M[text]
    raise RomsError(source, f"{var.name!r} has units {raw!r}; expected a length such as 'm' or 'km'")
