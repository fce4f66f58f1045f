"""Read ROMS output (NetCDF) into a :class:`~driftloc.layer.Layer` of east/north currents.

What this module handles, and how (facts from the ROMS documentation and mature readers):

* Staggering is decided from **dimension names**, never from array shapes: a variable on
  ``xi_u``/``eta_v`` is averaged to rho points (masked faces do not count); a variable already on
  ``xi_rho``/``eta_rho`` is taken as is. Real subsets exist where u/v carry the rho shape.
* Masks are applied **first**: land velocities of real files are not always NaN (packed int16 land
  values equal ``add_offset``). ``mask_rho`` is required; ``mask_u``/``mask_v`` are derived from it
  when absent. Packed variables are unpacked by xarray's CF decoding (``scale_factor``,
  ``add_offset``, ``_FillValue``).
* Rotation to geographic: ``east = u cos(angle) - v sin(angle)``, ``north = u sin(angle) +
  v cos(angle)`` (``angle`` in radians, 0 when the file has none).
* Depth: s-coordinate files are interpolated linearly in z between the two s-levels bracketing the
  requested depth (``Vtransform`` 1 or 2, ``s_rho``, ``Cs_r``, ``hc``, ``h``, ``zeta`` when present).
  Above the shallowest rho level the top level is used, between the deepest level and the bottom
  the bottom level is used; where the water column (``h + zeta``) is shallower than the layer, the
  cell is land for that layer. z-level files (a ``depth``/``z`` coordinate) interpolate linearly in
  depth. Surface-only files (``u_sur``/``v_sur``) are a depth-0 layer.
* Time: ``ocean_time`` (or ``time``) is decoded here, including the ``gregorian_proleptic``
  calendar spelling that CF libraries reject. A record is picked by nearest time or interpolated
  linearly between the two bracketing records; with no time given the whole series is kept.
* Geometry: positions are projected on a local plane about the domain centre; cell sizes come from
  ``pm``/``pn`` (1/m) when present, else from the projected rho positions.

Every problem with a file raises :class:`~driftloc.errors.RomsError` naming the file and the
problem.
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Sequence
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from driftloc.errors import RomsError
from driftloc.geo import LocalProjection
from driftloc.layer import Layer, cell_sizes_from_positions

#: candidate (u, v) variable pairs, in order of preference, and whether they are already east/north
VELOCITY_PAIRS: tuple[tuple[str, str, bool], ...] = (
    ("u", "v", False),
    ("u_sur", "v_sur", False),
    ("u_eastward", "v_northward", True),
    ("u_sur_eastward", "v_sur_northward", True),
)
TIME_NAMES = ("ocean_time", "time")
Z_NAMES = ("depth", "z", "z_rho", "level")
_STANDARD_CALENDARS = {
    "standard",
    "gregorian",
    "proleptic_gregorian",
    "gregorian_proleptic",
    "julian",
    "",
}
_UNIT_SECONDS = {
    "second": 1.0,
    "seconds": 1.0,
    "sec": 1.0,
    "secs": 1.0,
    "s": 1.0,
    "minute": 60.0,
    "minutes": 60.0,
    "min": 60.0,
    "mins": 60.0,
    "hour": 3600.0,
    "hours": 3600.0,
    "hr": 3600.0,
    "hrs": 3600.0,
    "h": 3600.0,
    "day": 86400.0,
    "days": 86400.0,
    "d": 86400.0,
}

TimeLike = datetime | np.datetime64 | str


def open_roms(
    path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    chunks: dict[str, int] | None = None,
) -> xr.Dataset:
    """Open a ROMS NetCDF file, or several files of one forecast concatenated along the time
    axis, lazily (times left undecoded); a clear error naming the file if one is not readable.

    ``chunks`` (e.g. ``{"ocean_time": 1}``) backs the variables with dask arrays, so a big
    multi-file forecast is read one record at a time; multi-file sets always open with dask.
    """
    if not isinstance(path, (str, os.PathLike)):
        paths = [Path(p) for p in path]
        if not paths:
            raise RomsError("<no files>", "no forecast files given")
        if len(paths) > 1:
            for p in paths:
                open_roms(p).close()  # each file readable, or the error names it
            try:
                return xr.open_mfdataset(
                    paths,
                    combine="nested",
                    concat_dim=_time_dim_of(paths[0]),
                    data_vars="minimal",
                    coords="minimal",
                    compat="override",
                    join="override",
                    decode_times=False,
                    mask_and_scale=True,
                    chunks=chunks or {},
                )
            except Exception as exc:
                raise RomsError(
                    paths[0], f"files do not combine into one forecast ({type(exc).__name__}: {exc})"
                ) from exc
        path = paths[0]
    path = Path(path)
    if not path.exists():
        raise RomsError(path, "file does not exist")
    try:
        return xr.open_dataset(path, decode_times=False, mask_and_scale=True, chunks=chunks)
    except Exception as exc:  # netCDF4/h5 raise many types for truncated or foreign files
        raise RomsError(path, f"not a readable NetCDF file ({type(exc).__name__}: {exc})") from exc


def _time_dim_of(path: Path) -> str:
    with xr.open_dataset(path, decode_times=False) as ds:
        return next((n for n in TIME_NAMES if n in ds.dims), "ocean_time")


def decode_times(ds: xr.Dataset, source: object = "<dataset>") -> NDArray[np.datetime64]:
    """Record times as ``datetime64[s]`` (UTC). A single ``NaT`` when the file has no time axis."""
    name = next((n for n in TIME_NAMES if n in ds.variables), None)
    if name is None:
        return np.array(["NaT"], dtype="datetime64[s]")
    var = ds[name]
    units = str(var.attrs.get("units", ""))
    calendar = str(var.attrs.get("calendar", "standard")).lower()
    if np.issubdtype(var.dtype, np.datetime64):
        return var.values.astype("datetime64[s]").reshape(-1)
    m = re.match(r"\s*(\w+)\s+since\s+(.+?)\s*$", units)
    if m is None or m.group(1).lower() not in _UNIT_SECONDS:
        raise RomsError(source, f"time variable {name!r} has units {units!r}, expected '<unit> since <date>'")
    if calendar not in _STANDARD_CALENDARS:
        raise RomsError(
            source,
            f"time variable {name!r} uses calendar {calendar!r}; only standard/gregorian calendars are supported",
        )
    ref_text = m.group(2).strip().replace("T", " ").rstrip("Z").strip()
    ref_text = re.sub(r"\s*(UTC|GMT)$", "", ref_text)
    try:
        ref = np.datetime64(ref_text.replace(" ", "T") if " " in ref_text else ref_text, "s")
    except ValueError as exc:
        raise RomsError(source, f"cannot parse reference date {m.group(2)!r} of {name!r}") from exc
    seconds = np.asarray(var.values, dtype=np.float64).reshape(-1) * _UNIT_SECONDS[m.group(1).lower()]
    if not np.all(np.isfinite(seconds)):
        raise RomsError(source, f"time variable {name!r} holds non-finite values")
    return ref + np.round(seconds).astype("timedelta64[s]")


def _as_datetime64(t: TimeLike) -> np.datetime64:
    if isinstance(t, datetime):
        if t.tzinfo is not None:
            t = t.astimezone(UTC).replace(tzinfo=None)
        return np.datetime64(t, "s")
    if isinstance(t, str):
        text = t.strip()
        if text.endswith("Z"):
            text = text[:-1]
        text = re.sub(r"[+-]00:?00$", "", text)
        return np.datetime64(text, "s")
    return np.datetime64(t, "s")


def _find_velocity(ds: xr.Dataset, source: object) -> tuple[str, str, bool]:
    for un, vn, geographic in VELOCITY_PAIRS:
        if un in ds.variables and vn in ds.variables:
            return un, vn, geographic
    present = sorted(str(k) for k in ds.variables)
    raise RomsError(
        source,
        "no velocity variables found (looked for "
        + ", ".join(f"{a}/{b}" for a, b, _ in VELOCITY_PAIRS)
        + f"); variables present: {present}",
    )


def _horizontal_dims(var: xr.DataArray) -> tuple[str, str]:
    return str(var.dims[-2]), str(var.dims[-1])


def _check_rho_grid(ds: xr.Dataset, source: object) -> tuple[int, int]:
    for name in ("lon_rho", "lat_rho", "mask_rho"):
        if name not in ds.variables:
            what = "land mask" if name == "mask_rho" else "rho-point coordinates"
            raise RomsError(source, f"missing {name!r} ({what})")
    dims = ds["mask_rho"].dims
    if len(dims) != 2:
        raise RomsError(source, f"'mask_rho' has dims {dims}, expected 2 horizontal dims")
    for name in ("lon_rho", "lat_rho"):
        if ds[name].dims != dims:
            raise RomsError(source, f"{name!r} has dims {ds[name].dims}, but 'mask_rho' has {dims}")
    ny, nx = (int(ds.sizes[d]) for d in dims)
    if ny < 2 or nx < 2:
        raise RomsError(source, f"rho grid is {ny}x{nx}; need at least 2x2 cells")
    return ny, nx


def _rho_dims(ds: xr.Dataset) -> tuple[str, str]:
    d = ds["mask_rho"].dims
    return str(d[0]), str(d[1])


def _mask01(values: NDArray[np.float64]) -> NDArray[np.bool_]:
    return np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0) > 0.5


def _to_rho(
    values: NDArray[np.float64],
    face_mask: NDArray[np.bool_] | None,
    axis_kind: Literal["xi", "eta", "rho"],
) -> NDArray[np.float64]:
    """Average staggered face values (``(..., ny, nx-1)`` for xi, ``(..., ny-1, nx)`` for eta) to
    rho points, ignoring masked or non-finite faces. Rho values with no valid face are 0 (the
    velocity component normal to two walls)."""
    vals = np.asarray(values, dtype=np.float64)
    if axis_kind == "rho":
        out = vals.copy()
        if face_mask is not None:
            out = np.where(face_mask, out, np.nan)
        return out
    valid = np.isfinite(vals)
    if face_mask is not None:
        valid &= face_mask
    open_face = np.ones(vals.shape, dtype=bool) if face_mask is None else np.broadcast_to(face_mask, vals.shape)
    vals = np.where(valid, vals, 0.0)
    axis = -1 if axis_kind == "xi" else -2

    def pair_sum(a: NDArray[np.float64]) -> NDArray[np.float64]:
        pad = [(0, 0)] * a.ndim
        pad[axis] = (1, 1)
        ap = np.pad(a, pad)
        lo = [slice(None)] * a.ndim
        hi = [slice(None)] * a.ndim
        lo[axis] = slice(0, -1)
        hi[axis] = slice(1, None)
        return ap[tuple(lo)] + ap[tuple(hi)]

    s = pair_sum(vals)
    n = pair_sum(valid.astype(np.float64))
    n_open = pair_sum(open_face.astype(np.float64))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s / np.maximum(n, 1.0)
    # no valid face: 0 between two walls, missing data (NaN) when an open face has no value
    return np.where(n > 0, mean, np.where(n_open > 0, np.nan, 0.0))


def _face_kind(var: xr.DataArray, rho_dims: tuple[str, str], which: str, source: object) -> Literal["xi", "eta", "rho"]:
    eta_d, xi_d = _horizontal_dims(var)
    if (eta_d, xi_d) == rho_dims:
        return "rho"
    if which == "u" and xi_d.startswith("xi_u") or xi_d == "xi_u":
        return "xi"
    if which == "v" and eta_d.startswith("eta_v") or eta_d == "eta_v":
        return "eta"
    raise RomsError(
        source,
        f"velocity {var.name!r} has horizontal dims {(eta_d, xi_d)}, expected rho dims {rho_dims} or the {'xi_u' if which == 'u' else 'eta_v'} staggered dim",
    )


def _face_mask(
    ds: xr.Dataset, kind: str, mask_rho: NDArray[np.bool_], which: str, shape: tuple[int, ...]
) -> NDArray[np.bool_] | None:
    if kind == "rho":
        return mask_rho
    name = "mask_u" if which == "u" else "mask_v"
    if name in ds.variables and ds[name].shape == shape:
        return _mask01(ds[name].values) & _derived_face_mask(mask_rho, kind)
    return _derived_face_mask(mask_rho, kind)


def _derived_face_mask(mask_rho: NDArray[np.bool_], kind: str) -> NDArray[np.bool_]:
    if kind == "xi":
        return mask_rho[:, :-1] & mask_rho[:, 1:]
    return mask_rho[:-1, :] & mask_rho[1:, :]


def _check_face_shape(kind: str, shape: tuple[int, int], ny: int, nx: int, name: str, source: object) -> None:
    expected = {"xi": (ny, nx - 1), "eta": (ny - 1, nx), "rho": (ny, nx)}[kind]
    if shape != expected:
        raise RomsError(
            source,
            f"{name!r} has horizontal shape {shape}, expected {expected} for a {kind} variable on a {ny}x{nx} rho grid",
        )


def _s_level_depths(ds: xr.Dataset, zeta: NDArray[np.float64] | None, source: object) -> NDArray[np.float64]:
    """z (metres, negative down) of rho points at every s-level: ``(nt or 1, ns, ny, nx)``."""
    missing = [n for n in ("s_rho", "Cs_r", "h") if n not in ds.variables]
    if missing:
        raise RomsError(source, f"s-coordinate velocities but missing {missing} needed to compute level depths")
    s = np.asarray(ds["s_rho"].values, dtype=np.float64)
    cs = np.asarray(ds["Cs_r"].values, dtype=np.float64)
    h = np.asarray(ds["h"].values, dtype=np.float64)
    hc = float(ds["hc"].values) if "hc" in ds.variables else 0.0
    vtrans = int(ds["Vtransform"].values) if "Vtransform" in ds.variables else 1
    if "Vtransform" not in ds.variables:
        warnings.warn(f"{source}: no Vtransform, assuming 1 (the ROMS default of older files)", stacklevel=3)
    if vtrans not in (1, 2):
        raise RomsError(source, f"Vtransform={vtrans} is not 1 or 2")
    z_eta = np.zeros((1, *h.shape)) if zeta is None else np.nan_to_num(zeta, nan=0.0)
    hh = h[None, None]
    ss = s[None, :, None, None]
    cc = cs[None, :, None, None]
    ze = z_eta[:, None]
    if vtrans == 1:
        z0 = hc * ss + (hh - hc) * cc
        with np.errstate(invalid="ignore", divide="ignore"):
            return z0 + ze * (1.0 + z0 / hh)
    z0 = (hc * ss + hh * cc) / (hc + hh)
    return ze + (ze + hh) * z0


def _interp_in_z(field: NDArray[np.float64], z: NDArray[np.float64], target: float) -> NDArray[np.float64]:
    """Linear interpolation along axis 1 of ``field`` (``(nt, nz, ny, nx)``) at height ``target``
    (metres, negative down) given level heights ``z`` (broadcastable, increasing along axis 1).
    Targets above the top level take the top value, below the deepest level the deepest value."""
    z = np.broadcast_to(z, field.shape)
    nz = field.shape[1]
    below = (z <= target).sum(axis=1)  # levels at or below target
    k = np.clip(below - 1, 0, nz - 2)
    k1 = k + 1
    z0 = np.take_along_axis(z, k[:, None], axis=1)[:, 0]
    z1 = np.take_along_axis(z, k1[:, None], axis=1)[:, 0]
    f0 = np.take_along_axis(field, k[:, None], axis=1)[:, 0]
    f1 = np.take_along_axis(field, k1[:, None], axis=1)[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.clip((target - z0) / (z1 - z0), 0.0, 1.0)
    w = np.where(np.isfinite(w), w, 0.0)
    return f0 + w * (f1 - f0)


def _time_axis(var: xr.DataArray) -> str | None:
    return next((str(d) for d in var.dims if str(d) in TIME_NAMES), None)


def _vertical_axis(var: xr.DataArray) -> str | None:
    return next((str(d) for d in var.dims if str(d).startswith("s_rho") or str(d) in Z_NAMES), None)


def _select_records(
    times: NDArray[np.datetime64],
    time: TimeLike | None,
    method: Literal["nearest", "linear"],
    source: object,
) -> list[tuple[int, int, float]]:
    """Which records to read: list of (k0, k1, w) meaning ``(1-w)*rec[k0] + w*rec[k1]``."""
    if time is None:
        return [(k, k, 0.0) for k in range(len(times))]
    t = _as_datetime64(time)
    if np.isnat(times).all():
        return [(0, 0, 0.0)]
    secs = (times - t).astype("timedelta64[s]").astype(np.int64)
    if method == "nearest" or len(times) == 1:
        return [(int(np.argmin(np.abs(secs))), int(np.argmin(np.abs(secs))), 0.0)]
    if t < times[0] or t > times[-1]:
        raise RomsError(
            source,
            f"time {t} is outside the file's records {times[0]} .. {times[-1]}; use time_method='nearest' to take the closest record",
        )
    k1 = int(np.searchsorted(times, t, side="left"))
    if times[k1] == t:
        return [(k1, k1, 0.0)]
    k0 = k1 - 1
    span = float((times[k1] - times[k0]).astype("timedelta64[s]").astype(np.int64))
    return [(k0, k1, float((t - times[k0]).astype("timedelta64[s]").astype(np.int64)) / span)]


def read_layer(
    source: str | os.PathLike[str] | Sequence[str | os.PathLike[str]] | xr.Dataset,
    depth: float = 0.0,
    time: TimeLike | None = None,
    time_method: Literal["nearest", "linear"] = "nearest",
    grid: str | os.PathLike[str] | xr.Dataset | None = None,
) -> Layer:
    """Read the horizontal currents of one depth layer from a ROMS file.

    Args:
        source: path of a ROMS history/average/forecast file, several paths of one forecast
            (concatenated along time, opened lazily with dask), or an opened Dataset.
        depth: layer depth in metres, positive down; 0 is the surface (the top s-level).
        time: a datetime (or ISO string) to select one record; ``None`` keeps every record
            (the time series used by the time-varying chain).
        time_method: ``"nearest"`` record or ``"linear"`` interpolation between the two records
            bracketing ``time``.
        grid: optional separate ROMS grid file supplying variables the history file lacks
            (``mask_rho``, ``h``, ``angle``, ``pm``/``pn``, coordinates).

    Returns:
        A :class:`Layer` with ``u, v`` of shape ``(nt, ny, nx)`` in m/s (east, north), NaN on land.

    Raises:
        RomsError: the file is missing or malformed; the message names the file and the problem.
    """
    if depth is None or not np.isfinite(depth) or depth < 0:
        raise RomsError(
            source if not isinstance(source, xr.Dataset) else "<dataset>",
            f"depth must be a finite number of metres >= 0 (positive down), got {depth!r}",
        )
    if isinstance(source, xr.Dataset):
        ds, name = source, str(source.encoding.get("source", "<dataset>"))
    elif isinstance(source, (str, os.PathLike)):
        ds, name = open_roms(source), str(source)
    else:
        files = [str(p) for p in source]
        ds, name = open_roms(files), files[0] if len(files) == 1 else f"{files[0]} (+{len(files) - 1} files)"
    if grid is not None:
        gds = grid if isinstance(grid, xr.Dataset) else open_roms(grid)
        extra = {k: gds[k] for k in gds.variables if k not in ds.variables}
        ds = ds.assign(extra)
    try:
        return _read_layer(ds, name, float(depth), time, time_method)
    finally:
        if not isinstance(source, xr.Dataset):
            ds.close()


def _read_layer(
    ds: xr.Dataset, name: str, depth: float, time: TimeLike | None, time_method: Literal["nearest", "linear"]
) -> Layer:
    ny, nx = _check_rho_grid(ds, name)
    rho_dims = _rho_dims(ds)
    un, vn, geographic = _find_velocity(ds, name)
    uvar, vvar = ds[un], ds[vn]
    for var in (uvar, vvar):
        if var.ndim < 2 or var.ndim > 4:
            raise RomsError(name, f"{var.name!r} has dims {var.dims}; expected (time, [level,] eta, xi)")
    ukind = _face_kind(uvar, rho_dims, "u", name)
    vkind = _face_kind(vvar, rho_dims, "v", name)
    _check_face_shape(ukind, uvar.shape[-2:], ny, nx, un, name)
    _check_face_shape(vkind, vvar.shape[-2:], ny, nx, vn, name)
    mask_rho = _mask01(ds["mask_rho"].values)
    if not mask_rho.any():
        raise RomsError(name, "mask_rho marks every cell as land")
    umask = _face_mask(ds, ukind, mask_rho, "u", uvar.shape[-2:])
    vmask = _face_mask(ds, vkind, mask_rho, "v", vvar.shape[-2:])

    times_all = decode_times(ds, name) if _time_axis(uvar) is not None else np.array(["NaT"], dtype="datetime64[s]")
    records = _select_records(times_all, time, time_method, name)

    zaxis = _vertical_axis(uvar)
    if zaxis is None and un.endswith("_sur") or zaxis is None:
        if depth > 0 and zaxis is None:
            raise RomsError(name, f"file holds a single (surface) layer of {un}/{vn}; depth must be 0 m, got {depth} m")
    land_for_layer = ~mask_rho

    def record(var: xr.DataArray, k: int) -> NDArray[np.float64]:
        tax = _time_axis(var)
        sel = var.isel({tax: k}) if tax is not None else var
        return np.asarray(sel.values, dtype=np.float64)

    zeta_all = None
    if zaxis is not None and zaxis.startswith("s_rho"):
        if "zeta" in ds.variables and _time_axis(ds["zeta"]) is not None:
            zeta_all = ds["zeta"]

    us, vs = [], []
    deep_land = np.zeros((ny, nx), dtype=bool)
    for k0, k1, w in records:
        comps = []
        for var, kind, fmask in ((uvar, ukind, umask), (vvar, vkind, vmask)):
            a0 = record(var, k0)
            a = a0 if k1 == k0 else (1 - w) * a0 + w * record(var, k1)
            comps.append(_to_rho(a, fmask, kind))
        ur, vr = comps
        if zaxis is not None and zaxis.startswith("s_rho"):
            zeta = None
            if zeta_all is not None:
                z0 = record(zeta_all, k0)
                zeta = (z0 if k1 == k0 else (1 - w) * z0 + w * record(zeta_all, k1))[None]
            z = _s_level_depths(ds, zeta, name)
            ur = _interp_in_z(ur[None], z, -depth)[0]
            vr = _interp_in_z(vr[None], z, -depth)[0]
            total = np.asarray(ds["h"].values, dtype=np.float64) + (0.0 if zeta is None else np.nan_to_num(zeta[0]))
            deep_land |= total < depth
        elif zaxis is not None:
            zvals = np.abs(np.asarray(ds[zaxis].values, dtype=np.float64)) if zaxis in ds.variables else None
            if zvals is None:
                raise RomsError(name, f"vertical dim {zaxis!r} has no coordinate values (depths in metres)")
            order = np.argsort(-zvals)  # deepest first, so heights increase along the axis
            zz = -zvals[order][None, :, None, None]
            ur2, vr2 = ur[order][None], vr[order][None]
            if depth > zvals.max():
                raise RomsError(name, f"depth {depth} m is below the deepest level {zvals.max()} m")
            ur = _interp_in_z(ur2, zz, -depth)[0]
            vr = _interp_in_z(vr2, zz, -depth)[0]
            deep_land |= ~(np.isfinite(ur) & np.isfinite(vr))
        us.append(ur)
        vs.append(vr)
    u = np.stack(us)
    v = np.stack(vs)
    if "angle" in ds.variables and not geographic:
        ang = np.nan_to_num(np.asarray(ds["angle"].values, dtype=np.float64))
        if ang.shape != (ny, nx):
            raise RomsError(name, f"'angle' has shape {ang.shape}, expected {(ny, nx)}")
        ca, sa = np.cos(ang), np.sin(ang)
        u, v = u * ca - v * sa, u * sa + v * ca
    elif not geographic:
        warnings.warn(f"{name}: no 'angle' variable; assuming the grid is aligned east/north", stacklevel=3)

    land = land_for_layer | deep_land
    if land.all():
        raise RomsError(name, f"no water at depth {depth} m: the water column is shallower than the layer everywhere")
    u = np.where(land[None], np.nan, u)
    v = np.where(land[None], np.nan, v)
    finite = np.isfinite(u) & np.isfinite(v)
    if not finite[:, ~land].any():
        raise RomsError(name, f"velocity {un}/{vn} is NaN on every water cell at depth {depth} m")
    if np.nanmax(np.hypot(u, v)) > 20.0:
        raise RomsError(
            name,
            f"velocities up to {np.nanmax(np.hypot(u, v)):.3g} exceed 20 m/s: units are not m/s or fill values are not marked",
        )

    lon = np.asarray(ds["lon_rho"].values, dtype=np.float64)
    lat = np.asarray(ds["lat_rho"].values, dtype=np.float64)
    if not (np.isfinite(lon).all() and np.isfinite(lat).all()):
        raise RomsError(name, "lon_rho/lat_rho contain non-finite values")
    if np.abs(lat).max() > 90:
        raise RomsError(name, "lat_rho has values outside [-90, 90]: not degrees")
    proj = LocalProjection(lon0=float(np.mean(lon)), lat0=float(np.mean(lat)))
    x, y = proj.forward(lon, lat)
    dx, dy = cell_sizes_from_positions(x, y)
    if "pm" in ds.variables and "pn" in ds.variables:
        pm = np.asarray(ds["pm"].values, dtype=np.float64)
        pn = np.asarray(ds["pn"].values, dtype=np.float64)
        if pm.shape == (ny, nx) and np.all(pm > 0) and np.all(pn > 0):
            dx, dy = 1.0 / pm, 1.0 / pn

    rec_times = np.array(
        [
            times_all[k0]
            if k0 == k1
            else times_all[k0]
            + np.timedelta64(
                int(round(w * (times_all[k1] - times_all[k0]).astype("timedelta64[s]").astype(np.int64))), "s"
            )
            for k0, k1, w in records
        ],
        dtype="datetime64[s]",
    )
    return Layer(
        lon=lon,
        lat=lat,
        x=x,
        y=y,
        dx=dx,
        dy=dy,
        u=u,
        v=v,
        land=land,
        times=rec_times,
        depth=depth,
        projection=proj,
        source=name,
        attrs={"velocity": f"{un}/{vn}", "vertical": zaxis or "surface"},
    )


def read_series(paths: Sequence[str | os.PathLike[str]], depth: float = 0.0) -> Layer:
    """Read every record of several files on the same grid into one time-ordered layer."""
    layers = [read_layer(p, depth=depth) for p in paths]
    if not layers:
        raise ValueError("read_series needs at least one file")
    base = layers[0]
    for lay in layers[1:]:
        if lay.shape != base.shape or not np.allclose(lay.lon, base.lon):
            raise RomsError(lay.source, f"grid differs from {base.source}; a series must share one grid")
    times = np.concatenate([lay.times for lay in layers])
    order = np.argsort(times, kind="stable")
    u = np.concatenate([lay.u for lay in layers])[order]
    v = np.concatenate([lay.v for lay in layers])[order]
    land = np.logical_or.reduce([lay.land for lay in layers])
    return replace(base, u=u, v=v, land=land, times=times[order], source=";".join(lay.source for lay in layers))
