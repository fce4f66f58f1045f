"""Finding and opening ROMS files: paths and globs, NetCDF opening with clear errors, grid files."""

from __future__ import annotations

import glob
import os
from collections.abc import Iterable
from pathlib import Path

import xarray as xr

from driftloc.errors import RomsError
from driftloc.roms.remote import dap_url, fetch, is_opendap, is_url

PathLike = str | os.PathLike[str]
_GLOB_CHARS = frozenset("*?[")
#: OPeNDAP datasets with at most this many records are read whole on opening
OPENDAP_WHOLE_RECORDS = 24


def open_roms(path: PathLike, chunks: dict[str, int] | None = None, *, lazy: bool = False) -> xr.Dataset:
    """Open one ROMS NetCDF file lazily (times left undecoded, packing and fill values decoded);
    a :class:`RomsError` naming the file when it is missing or not readable NetCDF.

    ``chunks`` (e.g. ``{"ocean_time": 1}``) backs the variables with dask arrays. ``path`` may
    be a URL (see :mod:`driftloc.roms.remote`): an OPeNDAP dataset is opened remotely with the
    netCDF4 engine, an HTTP(S) or S3 file is read from the local cache. ``lazy`` keeps a small
    OPeNDAP dataset remote too (for looking at its variables and attributes only).
    """
    if is_url(path):
        url = os.fspath(path)
        if not is_opendap(url):
            return open_roms(fetch(url).path, chunks, lazy=lazy)
        try:
            ds = xr.open_dataset(dap_url(url), engine="netcdf4", decode_times=False, mask_and_scale=True, chunks=chunks)
            # a few records (a NOAA OFS file holds one): read whole variables, one request each;
            # longer series (aggregations) by record hyperslabs, as the reader asks
            return ds.load() if not lazy and _n_records(ds) <= OPENDAP_WHOLE_RECORDS else ds
        except Exception as exc:  # netCDF-C reports DAP failures as OSError, KeyError, ...
            raise RomsError(path, f"cannot open OPeNDAP dataset ({type(exc).__name__}: {exc})") from exc
    p = Path(path)
    if not p.exists():
        raise RomsError(p, "file does not exist")
    try:
        return xr.open_dataset(p, decode_times=False, mask_and_scale=True, chunks=chunks)
    except Exception as exc:  # netCDF4/h5 raise many types for truncated or foreign files
        raise RomsError(p, f"not a readable NetCDF file ({type(exc).__name__}: {exc})") from exc


def _n_records(ds: xr.Dataset) -> int:
    from driftloc.roms.times import TIME_NAMES

    return max((int(ds.sizes[d]) for d in ds.sizes if str(d) in TIME_NAMES or "time" in str(d)), default=1)


def local_or_dap(item: PathLike) -> PathLike:
    """``item`` ready to open repeatedly: a remote file's cached path (fetched now, once), an
    OPeNDAP URL or a local path unchanged."""
    if is_url(item) and not is_opendap(os.fspath(item)):
        return fetch(os.fspath(item)).path
    return item


def with_grid(ds: xr.Dataset, grid: PathLike | xr.Dataset | None) -> xr.Dataset:
    """``ds`` plus the variables of a separate grid file it lacks (``mask_rho``, ``h``, ``angle``,
    ``pm``/``pn``, coordinates)."""
    if grid is None:
        return ds
    gds = grid if isinstance(grid, xr.Dataset) else open_roms(grid)
    return ds.assign({k: gds[k] for k in gds.variables if k not in ds.variables})


def expand_sources(items: Iterable[PathLike]) -> list[Path | str]:
    """The files named by ``items``: plain paths as given, glob patterns (``dir/*.nc``, also
    ``~``) expanded and sorted by name, URLs (OPeNDAP, HTTP(S), S3) as given, never through
    :class:`~pathlib.Path`; each once, in first-mention order.

    Raises:
        RomsError: a pattern matches no file, or ``items`` is empty.
    """
    out: list[Path | str] = []
    seen: set[Path | str] = set()
    for item in items:
        if is_url(item):
            if item not in seen:
                seen.add(str(item))
                out.append(str(item))
            continue
        text = os.path.expanduser(os.fspath(item))
        if _GLOB_CHARS & set(text) and not Path(text).exists():
            matches = sorted(glob.glob(text))
            if not matches:
                raise RomsError(text, "no file matches this pattern")
            paths = [Path(m) for m in matches]
        else:
            paths = [Path(text)]
        for p in paths:
            key: Path | str = p.resolve()
            if key not in seen:
                seen.add(key)
                out.append(p)
    if not out:
        raise RomsError("<no files>", "no ROMS files given")
    return out
