"""Read a layer from one ROMS file or from a forecast series of several files.

A series is what an operational forecast leaves behind: successive cycles, each repeating some
times of the one before. Like a THREDDS "best time series" aggregation, each time is taken from
the **newest cycle** that holds it, and every time appears once:

* a file's cycle is its reference time: a ``forecast_reference_time`` variable (or ``reftime``,
  ``time_run``), else the cycle in a NOAA OFS file name (``wcofs.t03z.20241017...`` is
  2024-10-17 03:00), else the file's first record time;
* between files of the same cycle time the one given later wins (a sorted glob puts later cycles
  and later forecast hours last);
* within one file, of records with the same time the last written wins.

Only the records that serve the result are read, one at a time.

The engine serves every forecast layout: what it asks of one file (open it, its record times and
positions, read records into a :class:`~driftloc.layer.Layer`) is a :class:`Layout`; native ROMS
(:data:`ROMS_LAYOUT`) is the default, the readers of :mod:`driftloc.readers` pass their own.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from driftloc.errors import RomsError
from driftloc.layer import Layer
from driftloc.roms.files import PathLike, local_or_dap, open_roms, with_grid
from driftloc.roms.reader import check_rho_grid, find_velocity, read_records
from driftloc.roms.times import TimeLike, bracket, cycle_time, record_times, seconds, unique_records

Source = PathLike | Sequence[PathLike] | xr.Dataset


@dataclass(frozen=True)
class SeriesPlan:
    """Which record of which file serves each time of a series.

    Attributes:
        files: the file names, as given.
        file_index, record: ``(n,)`` int64: file (position in ``files``) and record index of each
            kept time.
        times: ``(n,)`` datetime64[s], strictly increasing (a single ``NaT`` for a file without
            a time axis).
        cycles: each file's cycle time (``NaT`` if unknown).
        replaced: records not used because a newer cycle holds the same time.
        repeated: records not used because their own file repeats the time later.
    """

    files: tuple[str, ...]
    file_index: NDArray[np.int64]
    record: NDArray[np.int64]
    times: NDArray[np.datetime64]
    cycles: tuple[np.datetime64, ...]
    replaced: int
    repeated: int

    def describe(self) -> str:
        """One line: records, files, and what was dropped."""
        text = f"{len(self.times)} record(s) from {len(self.files)} file(s)"
        if self.replaced:
            text += f", {self.replaced} repeated time(s) taken from newer cycles"
        if self.repeated:
            text += f", {self.repeated} duplicate time(s) within a file dropped"
        return text


def plan_series(
    files: Sequence[str], times: Sequence[NDArray[np.datetime64]], cycles: Sequence[np.datetime64]
) -> SeriesPlan:
    """Plan a series from each file's record ``times`` and ``cycles`` (see the module docs)."""
    if len(files) == 1 and np.isnat(times[0]).all():
        return SeriesPlan(tuple(files), np.zeros(1, np.int64), np.zeros(1, np.int64), times[0][:1], tuple(cycles), 0, 0)
    parts, repeated = [], 0
    for f, (name, t) in enumerate(zip(files, times, strict=True)):
        if np.isnat(t).any():
            raise RomsError(name, "has records without a time; the files of a series need record times")
        keep = unique_records(t)
        repeated += len(t) - len(keep)
        parts.append((np.full(len(keep), f, np.int64), keep, t[keep]))
    file_index = np.concatenate([p[0] for p in parts])
    record = np.concatenate([p[1] for p in parts])
    t_all = np.concatenate([p[2] for p in parts]).astype("datetime64[s]")
    cyc = np.array([np.iinfo(np.int64).min if np.isnat(c) else seconds(c) for c in cycles], dtype=np.int64)
    # sort by time, then by cycle, then by file position: the last of each time wins
    order = np.lexsort((file_index, cyc[file_index], seconds(t_all)))
    ts = seconds(t_all)[order]
    winner = order[np.append(ts[1:] != ts[:-1], True)]
    return SeriesPlan(
        files=tuple(files),
        file_index=file_index[winner],
        record=record[winner],
        times=t_all[winner],
        cycles=tuple(cycles),
        replaced=len(order) - len(winner),
        repeated=repeated,
    )


def _items(source: Source) -> list[PathLike | xr.Dataset]:
    if isinstance(source, (str, os.PathLike, xr.Dataset)):
        return [source]
    items = list(source)
    if not items:
        raise RomsError("<no files>", "no ROMS files given")
    return items


def _name(item: PathLike | xr.Dataset) -> str:
    if isinstance(item, xr.Dataset):
        return str(item.encoding.get("source", "<dataset>"))
    return os.fspath(item)


class Layout(Protocol):
    """What the series engine asks of a forecast layout (a reader with its options bound)."""

    def open(self, item: PathLike | xr.Dataset, name: str) -> tuple[xr.Dataset, bool]:
        """The dataset of ``item`` ready to read, and whether it was opened here (to close)."""
        ...

    def scan(self, ds: xr.Dataset, name: str) -> tuple[NDArray[np.datetime64], NDArray[np.float64], NDArray[np.float64]]:
        """Record times ``(nt,)`` datetime64[s] and cell positions ``(ny, nx)`` lon, lat (degrees)."""
        ...

    def read_records(
        self, ds: xr.Dataset, name: str, depth: float, indices: Sequence[int], times: NDArray[np.datetime64]
    ) -> Layer:
        """Records ``indices`` (times ``times``) at ``depth`` m as a Layer (east/north m/s)."""
        ...


@dataclass(frozen=True)
class RomsLayout:
    """Native ROMS files, with an optional separate grid file (``grid``)."""

    grid: PathLike | xr.Dataset | None = None

    def open(self, item: PathLike | xr.Dataset, name: str) -> tuple[xr.Dataset, bool]:
        if isinstance(item, xr.Dataset):
            return with_grid(item, self.grid), False
        return with_grid(open_roms(item), self.grid), True

    def scan(self, ds: xr.Dataset, name: str) -> tuple[NDArray[np.datetime64], NDArray[np.float64], NDArray[np.float64]]:
        check_rho_grid(ds, name)
        un, _, _ = find_velocity(ds, name)
        times = record_times(ds, ds[un], name)
        lon = np.asarray(ds["lon_rho"].values, dtype=np.float64)
        lat = np.asarray(ds["lat_rho"].values, dtype=np.float64)
        return times, lon, lat

    def read_records(
        self, ds: xr.Dataset, name: str, depth: float, indices: Sequence[int], times: NDArray[np.datetime64]
    ) -> Layer:
        return read_records(ds, name, depth, indices, times)


#: native ROMS without a separate grid file
ROMS_LAYOUT = RomsLayout()


@dataclass(frozen=True)
class _Scan:
    """What planning needs of one file: record times, cycle, cell positions (degrees)."""

    times: NDArray[np.datetime64]
    cycle: np.datetime64
    lon: NDArray[np.float64]
    lat: NDArray[np.float64]


def _scan(item: PathLike | xr.Dataset, layout: Layout) -> _Scan:
    name = _name(item)
    ds, owned = layout.open(item, name)
    try:
        times, lon, lat = layout.scan(ds, name)
        return _Scan(times, cycle_time(ds, name, times, name), lon, lat)
    finally:
        if owned:
            ds.close()


def _check_one_grid(names: Sequence[str], scans: Sequence[_Scan]) -> None:
    """Every file of a series on the first file's rho grid, or an error naming the one that is not."""
    first = scans[0]
    for name, s in zip(names[1:], scans[1:], strict=True):
        if s.lon.shape != first.lon.shape:
            raise RomsError(
                name,
                f"grid {s.lon.shape} differs from {first.lon.shape} of {names[0]}; a series must share one grid",
            )
        if not (np.allclose(s.lon, first.lon, equal_nan=True) and np.allclose(s.lat, first.lat, equal_nan=True)):
            raise RomsError(name, f"cell positions (lon/lat) differ from those of {names[0]}; a series must share one grid")


def read_layer(
    source: Source,
    depth: float = 0.0,
    time: TimeLike | None = None,
    time_method: Literal["nearest", "linear"] = "nearest",
    grid: PathLike | xr.Dataset | None = None,
    layout: Layout | None = None,
) -> Layer:
    """Read the horizontal currents of one depth layer from a ROMS file or a forecast series.

    Args:
        source: path of a ROMS history/average/forecast file, several paths (the cycles of a
            forecast on one grid: see the module docs for which record serves each time), or an
            opened Dataset.
        depth: layer depth in metres, positive down; 0 is the surface (the top s-level).
        time: a datetime (or ISO string) to select one record; ``None`` keeps every record
            (the time series used by the time-varying chain).
        time_method: ``"nearest"`` record or ``"linear"`` interpolation between the two records
            bracketing ``time``.
        grid: optional separate ROMS grid file supplying variables the history file lacks
            (``mask_rho``, ``h``, ``angle``, ``pm``/``pn``, coordinates).
        layout: how to read each file (default native ROMS with ``grid``); the readers of
            :mod:`driftloc.readers` give theirs, ``grid`` is then theirs to use.

    Returns:
        A :class:`Layer` with ``u, v`` of shape ``(nt, ny, nx)`` in m/s (east, north), NaN on
        land, times strictly increasing; ``attrs`` say how the file was read (velocity names,
        face layout, ``time_sampling``, ``series``).

    Raises:
        RomsError: a file is missing or malformed; the message names the file and the problem.
    """
    given = _items(source)
    names = [_name(i) for i in given]
    items = [i if isinstance(i, xr.Dataset) else local_or_dap(i) for i in given]
    if depth is None or not np.isfinite(depth) or depth < 0:
        raise RomsError(names[0], f"depth must be a finite number of metres >= 0 (positive down), got {depth!r}")
    depth = float(depth)
    fmt: Layout = layout if layout is not None else RomsLayout(grid)
    scans = [_scan(i, fmt) for i in items]
    _check_one_grid(names, scans)
    plan = plan_series(names, [s.times for s in scans], [s.cycle for s in scans])
    if time is None:
        picks = [(k, k, 0.0) for k in range(len(plan.times))]
    else:
        label = names[0] if len(names) == 1 else f"{names[0]} (+{len(names) - 1} more files)"
        picks = [bracket(plan.times, time, time_method, label)]
    needed = sorted({k for a, b, _ in picks for k in (a, b)})
    layers: list[Layer] = []
    u_rows: dict[int, NDArray[np.float64]] = {}
    v_rows: dict[int, NDArray[np.float64]] = {}
    for f in sorted({int(plan.file_index[k]) for k in needed}):
        mine = [k for k in needed if plan.file_index[k] == f]
        ds, owned = fmt.open(items[f], names[f])
        try:
            lay = fmt.read_records(ds, names[f], depth, [int(plan.record[k]) for k in mine], plan.times[mine])
        finally:
            if owned:
                ds.close()
        layers.append(lay)
        for i, k in enumerate(mine):
            u_rows[k], v_rows[k] = lay.u[i], lay.v[i]
    u = np.stack([u_rows[a] if w == 0.0 else (1 - w) * u_rows[a] + w * u_rows[b] for a, b, w in picks])
    v = np.stack([v_rows[a] if w == 0.0 else (1 - w) * v_rows[a] + w * v_rows[b] for a, b, w in picks])
    times = np.array([_blend_time(plan.times[a], plan.times[b], w) for a, b, w in picks], dtype="datetime64[s]")
    land = np.logical_or.reduce([lay.land for lay in layers])
    samplings = {lay.attrs["time_sampling"] for lay in layers}
    base = layers[0]
    return Layer(
        lon=base.lon,
        lat=base.lat,
        x=base.x,
        y=base.y,
        dx=base.dx,
        dy=base.dy,
        u=np.where(land[None], np.nan, u),
        v=np.where(land[None], np.nan, v),
        land=land,
        times=times,
        depth=depth,
        projection=base.projection,
        source=names[0] if len(names) == 1 else ";".join(names),
        attrs={
            **base.attrs,
            "time_sampling": samplings.pop() if len(samplings) == 1 else "mixed",
            "series": plan.describe(),
        },
    )


def _blend_time(t0: np.datetime64, t1: np.datetime64, w: float) -> np.datetime64:
    if w == 0.0 or np.isnat(t0):
        return t0
    return t0 + np.timedelta64(int(round(w * float(seconds(t1) - seconds(t0)))), "s")


def read_series(paths: Sequence[PathLike], depth: float = 0.0) -> Layer:
    """Every time of several files on one grid as one time-ordered layer (newest cycle wins)."""
    return read_layer(list(paths), depth=depth)
