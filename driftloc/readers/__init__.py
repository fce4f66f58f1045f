"""Forecast readers: every layout of currents a user has, read into the same
:class:`~driftloc.layer.Layer` (east/north m/s on cells with positions, sizes, land, depth).

One module per layout behind one interface (:class:`~driftloc.readers.base.Reader`), like
xarray's backends:

* ``roms``: native ROMS (:mod:`driftloc.roms` does the work);
* ``croco``: CROCO history/average files, a separate grid file, time since initialization;
* ``cf`` (+ ``cfgrid``): CF gridded currents on 1-D/2-D lon/lat or a projected ``grid_mapping``;
* ``registry``: the readers and detection from a file's content;
* ``members``: ensemble member dimensions; ``timeorigin``: ``--time-origin``.

:func:`read_layer` reads one forecast (one member); :func:`read_members` reads every member of
an ensemble as a list of layers on one grid. Both take the files of a forecast series like
:func:`driftloc.roms.read_layer` (each time from the newest cycle).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import replace
from typing import Literal

import numpy as np
import xarray as xr

from driftloc.errors import RomsError
from driftloc.layer import Layer
from driftloc.readers.base import Bound, Reader, ReadOptions
from driftloc.readers.members import member_dimension
from driftloc.readers.registry import READER_NAMES, READERS, choose_reader, detect_reader, get_reader
from driftloc.roms.files import PathLike, local_or_dap, open_roms, with_grid
from driftloc.roms.series import read_layer as _read_series
from driftloc.roms.times import TimeLike

Source = PathLike | Sequence[PathLike] | xr.Dataset

__all__ = [
    "READERS",
    "READER_NAMES",
    "Bound",
    "ReadOptions",
    "Reader",
    "choose_reader",
    "count_members",
    "detect_reader",
    "get_reader",
    "read_layer",
    "read_members",
]


def _first(source: Source) -> PathLike | xr.Dataset:
    if isinstance(source, (str, os.PathLike, xr.Dataset)):
        return source
    items = list(source)
    if not items:
        raise RomsError("<no files>", "no forecast files given")
    return items[0]


def read_layer(
    source: Source,
    depth: float = 0.0,
    time: TimeLike | None = None,
    time_method: Literal["nearest", "linear"] = "nearest",
    *,
    reader: str | None = None,
    grid: PathLike | xr.Dataset | None = None,
    time_origin: TimeLike | None = None,
    member: int | None = None,
) -> Layer:
    """Read one depth layer of a forecast file (or series) of any layout driftloc reads.

    Args:
        source, depth, time, time_method: as :func:`driftloc.roms.read_layer` (depth in metres,
            positive down; ``time=None`` keeps every record).
        reader: a reader's name (``roms``, ``croco``, ``cf``); ``None`` detects it from the
            first file's content.
        grid: a separate grid file (CROCO ``*_grd.nc``, ROMS files without coordinates).
        time_origin: calendar origin for a time axis "since initialization" (required then).
        member: ensemble member to read (``None``: member 0 of a file with members).

    Returns:
        A :class:`Layer`; ``attrs["reader"]`` names the reader, ``attrs["reader_reason"]`` why it
        was chosen, ``attrs["velocity"]`` the variables read; an ensemble's layer also has
        ``member``, ``members`` and ``member_dim``.

    Raises:
        RomsError: no reader recognises the file, or the file is malformed for its reader.
    """
    chosen, why = choose_reader(_first(source), reader, grid)
    bound = Bound(chosen, ReadOptions(grid=grid, time_origin=time_origin, member=member))
    layer = _read_series(source, depth=depth, time=time, time_method=time_method, layout=bound)
    return replace(layer, attrs={**layer.attrs, "reader": chosen.name, "reader_reason": why})


def count_members(source: Source, *, grid: PathLike | xr.Dataset | None = None) -> tuple[str, int] | None:
    """The member dimension of the first file of ``source`` and its length (``None``: no members)."""
    first = _first(source)
    if isinstance(first, xr.Dataset):
        return member_dimension(with_grid(first, grid))
    ds = open_roms(local_or_dap(first), lazy=True)
    try:
        return member_dimension(ds)
    finally:
        ds.close()


def read_members(
    source: Source,
    depth: float = 0.0,
    time: TimeLike | None = None,
    time_method: Literal["nearest", "linear"] = "nearest",
    *,
    reader: str | None = None,
    grid: PathLike | xr.Dataset | None = None,
    time_origin: TimeLike | None = None,
) -> list[Layer]:
    """Every member of an ensemble forecast as one layer each, in member order.

    The members share the grid, times and depth; a member's layer is what
    ``read_layer(..., member=k)`` gives (``attrs["member"] == str(k)``). Land is the union over
    the members (a cell missing in one member is land in all), so the layers' cells are the same.
    A file without a member dimension gives a list of one layer.

    Returns:
        ``K`` layers with ``u, v`` of shape ``(nt, ny, nx)`` each.
    """
    found = count_members(source, grid=grid)
    n = 1 if found is None else found[1]
    layers = [
        read_layer(
            source,
            depth,
            time,
            time_method,
            reader=reader,
            grid=grid,
            time_origin=time_origin,
            member=k if found else None,
        )
        for k in range(n)
    ]
    if n == 1:
        return layers
    land = np.logical_or.reduce([lay.land for lay in layers])
    return [
        replace(lay, land=land, u=np.where(land[None], np.nan, lay.u), v=np.where(land[None], np.nan, lay.v))
        for lay in layers
    ]
