"""Geodesy helpers: a local tangent-plane projection and great-circle distances.

The cell-mapping model works in metres on a local plane so that ``dt * F`` (seconds times m/s) is a
real displacement. We use an equirectangular projection about a reference point (the domain
centre): ``x = R cos(lat0) (lon - lon0)``, ``y = R (lat - lat0)``, angles in radians, R the mean
Earth radius. Over a regional ROMS domain (a few hundred km) its distance error stays well under
one per cent, far below a grid cell; distances reported to users use the haversine formula.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

EARTH_RADIUS_M = 6_371_008.8  # mean Earth radius (IUGG), metres


@dataclass(frozen=True)
class LocalProjection:
    """Equirectangular projection about (``lon0``, ``lat0``) in degrees; x east, y north, metres."""

    lon0: float
    lat0: float

    def forward(self, lon: ArrayLike, lat: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Degrees to metres; arrays of any (equal) shape."""
        lon = np.asarray(lon, dtype=np.float64)
        lat = np.asarray(lat, dtype=np.float64)
        dlon = (lon - self.lon0 + 180.0) % 360.0 - 180.0
        x = EARTH_RADIUS_M * np.cos(np.deg2rad(self.lat0)) * np.deg2rad(dlon)
        y = EARTH_RADIUS_M * np.deg2rad(lat - self.lat0)
        return x, y

    def inverse(self, x: ArrayLike, y: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Metres to degrees (lon, lat)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        lat = self.lat0 + np.rad2deg(y / EARTH_RADIUS_M)
        lon = self.lon0 + np.rad2deg(x / (EARTH_RADIUS_M * np.cos(np.deg2rad(self.lat0))))
        return lon, lat


def haversine_m(lon1: ArrayLike, lat1: ArrayLike, lon2: ArrayLike, lat2: ArrayLike) -> NDArray[np.float64]:
    """Great-circle distance in metres between points given in degrees (broadcasting)."""
    lon1, lat1, lon2, lat2 = (np.deg2rad(np.asarray(a, dtype=np.float64)) for a in (lon1, lat1, lon2, lat2))
    a = np.sin((lat2 - lat1) / 2) ** 2 + np.cos(lat1) * np.cos(lat2) * np.sin((lon2 - lon1) / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def _hemisphere(value: float, digits: int, positive: str, negative: str) -> str:
    if not np.isfinite(value):
        return "—"
    text = f"{abs(value):.{digits}f}"
    # a value that rounds to zero has no hemisphere to speak of: written as the positive one
    neg = value < 0 and float(text) != 0.0
    return f"{text}° {negative if neg else positive}"


def format_latitude(lat: float, digits: int = 4) -> str:
    """``"47.1234° N"`` / ``"33.9000° S"``: degrees with their hemisphere, as the dashboard writes them."""
    return _hemisphere(float(lat), digits, "N", "S")


def format_longitude(lon: float, digits: int = 4) -> str:
    """``"124.6000° W"`` / ``"8.2500° E"``: degrees east written with their hemisphere."""
    return _hemisphere(float(lon), digits, "E", "W")


def format_position(lat: float, lon: float, digits: int = 4) -> str:
    """``"45.0000° N, 124.6000° W"``."""
    return f"{format_latitude(lat, digits)}, {format_longitude(lon, digits)}"
