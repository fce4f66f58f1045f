"""The interface every forecast reader implements, and the options a read is given.

A reader turns one layout of forecast files (native ROMS, CROCO, CF gridded currents) into the
same :class:`~driftloc.layer.Layer`: east/north currents (m/s) on cells with their positions,
sizes, land mask and depth. Like xarray's backends, a reader says whether it recognises an
opened dataset (:meth:`Reader.detect`) and reads it; the series engine
(:func:`driftloc.roms.series.read_layer`) does the rest (several files, cycles, record times).

Opening is shared (:class:`Bound`): the file (or URL), then a separate grid file's variables,
then the reader's own renames (:meth:`Reader.prepare`), then a calendar origin for a time axis
that has none (``time_origin``), then one member of an ensemble.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from driftloc.layer import Layer
from driftloc.readers.members import member_attrs, select_member
from driftloc.readers.timeorigin import with_time_origin
from driftloc.roms.files import PathLike, open_roms, with_grid
from driftloc.roms.times import TimeLike

Scan = tuple[NDArray[np.datetime64], NDArray[np.float64], NDArray[np.float64]]


@dataclass(frozen=True)
class ReadOptions:
    """How to open the files of one read.

    Attributes:
        grid: a separate grid file (path, URL or Dataset) whose variables the files lack
            (coordinates, masks, ``h``, ``angle``, ``pm``/``pn``).
        time_origin: the calendar origin of a time axis given "since initialization" (units
            ``second`` with no ``since <date>``); it replaces the file's origin when it has one.
        member: index of the ensemble member to read in a file with a member dimension
            (``ensemble_member``, ``realization``); ``None`` reads member 0.
    """

    grid: PathLike | xr.Dataset | None = None
    time_origin: TimeLike | None = None
    member: int | None = None


class Reader(Protocol):
    """One layout of forecast files.

    Attributes:
        name: what ``--reader`` accepts (``roms``, ``croco``, ``cf``).
        description: one line for help texts and docs.
    """

    name: str
    description: str

    def detect(self, ds: xr.Dataset) -> str | None:
        """Why this reader reads ``ds`` (a short reason), or ``None`` when it does not."""
        ...

    def prepare(self, ds: xr.Dataset, name: str) -> xr.Dataset:
        """``ds`` with this layout's names made the reader's own (e.g. CROCO's ``Cs_rho``)."""
        ...

    def scan(self, ds: xr.Dataset, name: str) -> Scan:
        """Record times ``(nt,)`` datetime64[s] and cell positions ``(ny, nx)`` lon, lat (degrees)."""
        ...

    def read_records(
        self, ds: xr.Dataset, name: str, depth: float, indices: Sequence[int], times: NDArray[np.datetime64]
    ) -> Layer:
        """Records ``indices`` (times ``times``) at ``depth`` m, positive down, as a Layer with
        ``u, v`` ``(len(indices), ny, nx)`` east/north m/s, NaN on land; ``attrs["velocity"]``
        names the variables read."""
        ...


@dataclass(frozen=True)
class Bound:
    """A reader with the options of one read: the :class:`~driftloc.roms.series.Layout` the
    series engine uses."""

    reader: Reader
    options: ReadOptions = ReadOptions()

    def open(self, item: PathLike | xr.Dataset, name: str) -> tuple[xr.Dataset, bool]:
        """The dataset of ``item`` ready to read, and whether it was opened here."""
        owned = not isinstance(item, xr.Dataset)
        ds = open_roms(item) if owned else item  # type: ignore[arg-type]
        try:
            ds = with_grid(ds, self.options.grid)
            ds = self.reader.prepare(ds, name)
            ds = with_time_origin(ds, name, self.options.time_origin)
            ds = select_member(ds, name, self.options.member)
        except Exception:
            if owned:
                ds.close()
            raise
        return ds, owned

    def scan(self, ds: xr.Dataset, name: str) -> Scan:
        return self.reader.scan(ds, name)

    def read_records(
        self, ds: xr.Dataset, name: str, depth: float, indices: Sequence[int], times: NDArray[np.datetime64]
    ) -> Layer:
        layer = self.reader.read_records(ds, name, depth, indices, times)
        attrs = {**layer.attrs, "reader": self.reader.name}
        attrs.update(member_attrs(ds))
        return replace(layer, attrs=attrs)
