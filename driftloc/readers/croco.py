"""CROCO history and average files: ROMS's C-grid with CROCO's names, the grid often in a
separate ``*_grd.nc`` (``--grid``), time "since initialization" (``--time-origin``).

What differs from native ROMS, and how it is made ROMS's before the ROMS reader reads it:

* ``Cs_rho`` (ROMS: ``Cs_r``); ``hc``, ``Vtransform`` also as global attributes;
* ``time`` and ``scrum_time`` in seconds, possibly without a calendar origin (the read refuses it
  unless ``time_origin`` is given; see :mod:`driftloc.readers.timeorigin`);
* ``mask_rho``, ``angle``, ``pm``/``pn`` (and in some set-ups ``lon_rho``/``lat_rho``) only in
  the grid file.
"""

from __future__ import annotations

import warnings

import numpy as np
import xarray as xr

from driftloc.errors import RomsError
from driftloc.readers.roms import RomsReader

#: the grid file holds these when the history file does not
GRID_VARIABLES = ("lon_rho", "lat_rho", "mask_rho")
#: a file whose top s-level lies below this s holds a vertical subset (no surface layer)
_SURFACE_S = -0.1


class CrocoReader(RomsReader):
    """CROCO: ROMS's C-grid with ``Cs_rho``, ``scrum_time``, global ``hc``/``Vtransform``; once
    prepared, scanned and read as ROMS (:class:`~driftloc.readers.roms.RomsReader`)."""

    name = "croco"
    description = "CROCO history/average files (ROMS C-grid, scrum_time, Cs_rho; --grid, --time-origin)"

    def detect(self, ds: xr.Dataset) -> str | None:
        kind = str(ds.attrs.get("type", ""))
        if kind.upper().startswith("CROCO"):
            return f"type {kind!r}"
        if "scrum_time" in ds.variables:
            return "a scrum_time variable"
        if "Cs_rho" in ds.variables and "Cs_r" not in ds.variables and "s_rho" in ds.dims:
            return "s-levels with Cs_rho"
        return None

    def prepare(self, ds: xr.Dataset, name: str) -> xr.Dataset:
        out = ds
        if "Cs_rho" in out.variables and "Cs_r" not in out.variables:
            out = out.assign(Cs_r=out["Cs_rho"])
        for key in ("hc", "Vtransform"):
            if key not in out.variables and key in out.attrs:
                try:
                    out = out.assign({key: ((), float(np.ravel(out.attrs[key])[0]))})
                except (TypeError, ValueError) as exc:
                    raise RomsError(name, f"global attribute {key}={out.attrs[key]!r} is not a number") from exc
        if "time" in out.dims and "time" not in out.variables and "scrum_time" in out.variables:
            out = out.assign_coords(time=out["scrum_time"])
        missing = [n for n in GRID_VARIABLES if n not in out.variables]
        if missing:
            raise RomsError(
                name,
                f"missing {missing}: CROCO writes the grid (coordinates, land mask, angle, pm/pn) to a separate "
                "file; give it with --grid FILE (read_layer(..., grid=...))",
            )
        if "s_rho" in out.variables and out["s_rho"].size and float(np.max(out["s_rho"].values)) < _SURFACE_S:
            warnings.warn(
                f"{name}: the s-levels stop at s = {float(np.max(out['s_rho'].values)):.3f} (a vertical subset "
                "without the surface layers): a depth above the top level takes that level's currents",
                stacklevel=2,
            )
        return out


CROCO = CrocoReader()
