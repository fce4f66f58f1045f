"""A calendar origin for time axes written "since initialization" (CROCO's ``time``/``scrum_time``
in ``second``, no ``since <date>``), given by the user as ``--time-origin``.

Without an origin such a file's records have no date, and the models built from it could not be
matched to a drifter's log; it is refused with an error naming ``--time-origin``.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import xarray as xr

from driftloc.errors import RomsError
from driftloc.roms.times import TIME_NAMES, TimeLike, as_datetime64

#: time axes (dimension coordinates) that may need an origin
ORIGIN_NAMES = TIME_NAMES
_SINCE = re.compile(r"^\s*(\w+)\s+since\s+", re.IGNORECASE)


def with_time_origin(ds: xr.Dataset, source: object, origin: TimeLike | None) -> xr.Dataset:
    """``ds`` with ``origin`` as the calendar origin of its time variables.

    A time variable whose units have no ``since <date>`` gets ``<units> since <origin>``; one
    that has an origin gets ``origin`` instead (with a warning naming both).

    Raises:
        RomsError: a time variable has no origin and ``origin`` is ``None``; the message names
            ``--time-origin``.
    """
    names = [
        n for n in ORIGIN_NAMES if n in ds.variables and n in ds.dims and not np.issubdtype(ds[n].dtype, np.datetime64)
    ]
    if not names:
        return ds
    when = None if origin is None else str(as_datetime64(origin))
    out = ds
    for name in names:
        var = ds[name]
        units = str(var.attrs.get("units", "")).strip()
        match = _SINCE.match(units)
        if match is None and when is None:
            raise RomsError(
                source,
                f"time variable {name!r} has units {units or '(none)'!r} with no calendar origin "
                f"({str(var.attrs.get('long_name', 'since an unknown start'))!r}); give the start date with "
                "--time-origin YYYY-MM-DDTHH:MM:SS (read_layer(..., time_origin=...))",
            )
        if when is None:
            continue
        unit = match.group(1) if match is not None else (units or "seconds")
        if match is not None:
            warnings.warn(
                f"{source}: {name!r} units {units!r} replaced by '{unit} since {when}' (time origin given)",
                stacklevel=4,
            )
        out = out.assign({name: var.assign_attrs(units=f"{unit} since {when}")})
    return out
