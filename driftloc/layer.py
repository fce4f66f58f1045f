"""The 2-D current field of one depth layer on a (curvilinear) grid: what ingest produces.

A :class:`Layer` is the boundary between "reading ocean-model files" (``roms``, ``fields``) and
"building the Markov chain" (``cellmap``). Everything is on rho points, row-major ``(eta, xi)``
arrays of shape ``(ny, nx)``; velocities are already rotated to east/north.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from driftloc.geo import LocalProjection

if TYPE_CHECKING:  # xarray only for to_dataset: the chain and the HMM load without it
    import xarray as xr


@dataclass(frozen=True, eq=False)
class Layer:
    """Horizontal currents of one depth layer.

    Attributes:
        lon, lat: ``(ny, nx)`` float64, degrees east / north of rho points.
        x, y: ``(ny, nx)`` float64, metres east / north on ``projection``'s local plane.
        dx, dy: ``(ny, nx)`` float64, cell size in metres along xi / eta.
        u, v: ``(nt, ny, nx)`` float64, eastward / northward velocity in m/s; NaN where no water.
        land: ``(ny, nx)`` bool, land from the mask or water column shallower than ``depth``.
        times: ``(nt,)`` datetime64[s] of the records (``NaT`` when the file has no time).
        depth: layer depth in metres, positive down (0 = surface).
        projection: the local plane ``x, y`` live on.
        source: where the field came from (file path or analytic field name).
    """

    lon: NDArray[np.float64]
    lat: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    dx: NDArray[np.float64]
    dy: NDArray[np.float64]
    u: NDArray[np.float64]
    v: NDArray[np.float64]
    land: NDArray[np.bool_]
    times: NDArray[np.datetime64]
    depth: float
    projection: LocalProjection
    source: str = ""
    attrs: dict[str, str] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape ``(ny, nx)`` (eta, xi)."""
        return self.lon.shape  # type: ignore[return-value]

    @property
    def n_records(self) -> int:
        return int(self.u.shape[0])

    def excluded(self, littoral: int = 1) -> NDArray[np.bool_]:
        """Cells the drifter cannot occupy: land, cells without a finite velocity in every record,
        and a littoral band of ``littoral`` cells (8-connected) around land.

        Returns a ``(ny, nx)`` bool array. ``littoral=0`` keeps every wet cell.
        """
        if littoral < 0:
            raise ValueError(f"littoral band must be >= 0 cells, got {littoral}")
        bad = self.land | ~np.all(np.isfinite(self.u) & np.isfinite(self.v), axis=0)
        if littoral > 0 and self.land.any():
            band = ndimage.binary_dilation(self.land, structure=np.ones((3, 3), dtype=bool), iterations=littoral)
            bad = bad | band
        return bad

    def to_dataset(self) -> xr.Dataset:
        """The layer as an xarray Dataset with dims ``(time, eta, xi)`` (for users and plots)."""
        import xarray as xr

        dims2 = ("eta", "xi")
        return xr.Dataset(
            {
                "u": (("time", *dims2), self.u, {"units": "m s-1", "long_name": "eastward velocity"}),
                "v": (("time", *dims2), self.v, {"units": "m s-1", "long_name": "northward velocity"}),
                "land": (dims2, self.land),
                "dx": (dims2, self.dx, {"units": "m"}),
                "dy": (dims2, self.dy, {"units": "m"}),
            },
            coords={
                "lon": (dims2, self.lon, {"units": "degrees_east"}),
                "lat": (dims2, self.lat, {"units": "degrees_north"}),
                "time": ("time", self.times),
            },
            attrs={"depth_m": self.depth, "source": self.source, **self.attrs},
        )

    def select_record(self, k: int) -> Layer:
        """A one-record layer holding record ``k`` (frozen field at that time)."""
        return replace(self, u=self.u[k : k + 1], v=self.v[k : k + 1], times=self.times[k : k + 1])


def cell_sizes_from_positions(
    x: NDArray[np.float64], y: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cell sizes in metres along xi (axis 1) and eta (axis 0) from rho-point positions in metres."""
    ny, nx = x.shape
    if nx > 1:
        dx = np.hypot(np.gradient(x, axis=1), np.gradient(y, axis=1))
    else:
        dx = np.full(x.shape, np.nan)
    if ny > 1:
        dy = np.hypot(np.gradient(x, axis=0), np.gradient(y, axis=0))
    else:
        dy = np.full(x.shape, np.nan)
    dx = np.where(np.isfinite(dx), dx, dy)
    dy = np.where(np.isfinite(dy), dy, dx)
    return dx, dy
