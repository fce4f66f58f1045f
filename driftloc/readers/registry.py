"""The readers driftloc has, and which one reads a file: by its content (variables, standard
names, dimensions), in the order of :data:`READERS` (CROCO before ROMS, whose C-grid it shares;
CF last), or by name (``--reader NAME``)."""

from __future__ import annotations

import os

import xarray as xr

from driftloc.errors import RomsError
from driftloc.readers.base import Reader
from driftloc.readers.cf import CF
from driftloc.readers.croco import CROCO
from driftloc.readers.roms import ROMS
from driftloc.roms.files import PathLike, local_or_dap, open_roms, with_grid

#: every reader, in detection order
READERS: tuple[Reader, ...] = (CROCO, ROMS, CF)
READER_NAMES: tuple[str, ...] = tuple(r.name for r in READERS)


def get_reader(name: str) -> Reader:
    """The reader called ``name``; a :class:`RomsError` listing the names otherwise."""
    for reader in READERS:
        if reader.name == name:
            return reader
    raise RomsError("--reader", f"unknown reader {name!r}; readers: {', '.join(READER_NAMES)}")


def detect_reader(ds: xr.Dataset, source: object = "<dataset>") -> tuple[Reader, str]:
    """The first reader of :data:`READERS` that recognises ``ds``, and why.

    Raises:
        RomsError: no reader recognises the file; the message lists its variables and the
            readers (``--reader NAME`` forces one).
    """
    for reader in READERS:
        why = reader.detect(ds)
        if why:
            return reader, why
    raise RomsError(
        source,
        "no reader recognises this file (native ROMS dims xi_rho/eta_rho, CROCO, or CF currents such as "
        f"uo/vo, eastward_sea_water_velocity); variables present: {sorted(str(k) for k in ds.variables)}; "
        f"force one with --reader {{{','.join(READER_NAMES)}}}",
    )


def choose_reader(
    source: PathLike | xr.Dataset, reader: str | None = None, grid: PathLike | xr.Dataset | None = None
) -> tuple[Reader, str]:
    """The reader of ``source`` (a path, URL or Dataset; with ``grid``'s variables) and why:
    ``reader`` by name when given (``"--reader NAME"``), else detected from the content."""
    if reader is not None:
        return get_reader(reader), f"--reader {reader}"
    if isinstance(source, xr.Dataset):
        return detect_reader(with_grid(source, grid), source.encoding.get("source", "<dataset>"))
    ds = open_roms(local_or_dap(source), lazy=True)  # names and attributes only
    try:
        return detect_reader(with_grid(ds, grid), os.fspath(source))
    finally:
        ds.close()
