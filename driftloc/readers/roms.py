"""Native ROMS history, average and forecast files (C-grid, s-levels or z-levels, ``angle``):
the reader of :mod:`driftloc.roms`, behind the reader interface."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from driftloc.layer import Layer
from driftloc.readers.base import Scan
from driftloc.roms.reader import read_records
from driftloc.roms.series import ROMS_LAYOUT

#: dimension and variable names only ROMS-like files have
ROMS_DIMS = ("xi_rho", "eta_rho", "xi_u", "eta_v")
ROMS_VARIABLES = ("ocean_time", "lon_rho", "mask_rho", "s_rho", "u_sur", "u_eastward")


class RomsReader:
    """Native ROMS: ``u``/``v`` on C-grid faces (or ``u_eastward``/``v_northward``, surface
    ``u_sur``/``v_sur``), rho-point ``lon_rho``/``lat_rho``/``mask_rho``, ``angle``, ``pm``/``pn``."""

    name = "roms"
    description = "native ROMS (C-grid xi_rho/eta_rho, s- or z-levels, angle; --grid for a separate grid file)"

    def detect(self, ds: xr.Dataset) -> str | None:
        dims = [d for d in ROMS_DIMS if d in ds.dims]
        if dims:
            return f"ROMS dimensions {', '.join(dims)}"
        names = [n for n in ROMS_VARIABLES if n in ds.variables]
        return f"ROMS variables {', '.join(names)}" if names else None

    def prepare(self, ds: xr.Dataset, name: str) -> xr.Dataset:
        return ds

    def scan(self, ds: xr.Dataset, name: str) -> Scan:
        return ROMS_LAYOUT.scan(ds, name)

    def read_records(
        self, ds: xr.Dataset, name: str, depth: float, indices: Sequence[int], times: NDArray[np.datetime64]
    ) -> Layer:
        return read_records(ds, name, depth, indices, times)


ROMS = RomsReader()
