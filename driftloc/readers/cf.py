"""CF gridded currents: Copernicus Marine (``uo``/``vo``), HYCOM (``water_u``/``water_v``), MET
Norway's z-level products (``x_/y_sea_water_velocity`` on a polar-stereographic grid) and any
file with ``eastward_/northward_sea_water_velocity`` by standard name.

* Velocities: a pair by standard name (east/north, or along the grid's axes, which are rotated
  to east/north with the grid's axis directions, :mod:`driftloc.readers.cfgrid`), else by the
  common names; units converted to m/s; packing and fill values decoded.
* Vertical: a z-level dimension (``positive`` up or down, else by standard name, name or sign);
  a depth between two levels is interpolated linearly, a depth above the shallowest level takes
  it, a depth below a cell's deepest finite level makes the cell land; no vertical dimension
  serves depth 0 only.
* Land: a mask variable (``sea_binary_mask``/``land_binary_mask`` by standard name, or ``mask``,
  ``mask_rho``, ``landmask``, ``lsm`` with ``flag_meanings``/``option_0/1`` saying which value is
  water; a bare ``mask`` is 1 on water), and cells whose velocity is missing in every record.
* Time: a dimension with ``axis: T`` or ``standard_name: time`` is the record axis.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from driftloc.errors import RomsError
from driftloc.geo import LocalProjection
from driftloc.layer import Layer
from driftloc.readers.base import Scan
from driftloc.readers.cfgrid import Grid, horizontal_grid
from driftloc.roms.reader import MAX_SPEED_MS
from driftloc.roms.times import TIME_NAMES, record_times, time_axis, time_sampling
from driftloc.roms.units import length_factor, velocity_factor

#: standard-name pairs: (u, v, along the grid's axes?)
STANDARD_PAIRS: tuple[tuple[str, str, bool], ...] = (
    ("eastward_sea_water_velocity", "northward_sea_water_velocity", False),
    ("surface_eastward_sea_water_velocity", "surface_northward_sea_water_velocity", False),
    ("x_sea_water_velocity", "y_sea_water_velocity", True),
    ("sea_water_x_velocity", "sea_water_y_velocity", True),
)
#: name pairs read as east/north when no standard name says otherwise
NAME_PAIRS: tuple[tuple[str, str], ...] = (("uo", "vo"), ("water_u", "water_v"), ("ugos", "vgos"))
MASK_NAMES = ("mask", "mask_rho", "landmask", "land_mask", "lsm", "sea_mask", "wetdry_mask")
Z_STANDARD_NAMES = {"depth": "down", "height": "up", "altitude": "up", "depth_below_geoid": "down"}
Z_NAMES = ("depth", "z", "lev", "level", "deptht", "depthu", "depthv", "zlev", "nav_lev")


def velocity_pair(ds: xr.Dataset, source: object) -> tuple[str, str, bool]:
    """Names of the (u, v) variables and whether they lie along the grid's axes."""
    by_standard = {str(v.attrs.get("standard_name", "")): str(k) for k, v in ds.data_vars.items()}
    for su, sv, along_axes in STANDARD_PAIRS:
        un = next((n for s, n in by_standard.items() if s == su or s.startswith(su + "_")), None)
        vn = next((n for s, n in by_standard.items() if s == sv or s.startswith(sv + "_")), None)
        if un is not None and vn is not None:
            return un, vn, along_axes
    for un, vn in NAME_PAIRS:
        if un in ds.data_vars and vn in ds.data_vars:
            return un, vn, False
    raise RomsError(
        source,
        "no CF current variables found (looked for standard names "
        + ", ".join(f"{a}/{b}" for a, b, _ in STANDARD_PAIRS)
        + " and names "
        + ", ".join(f"{a}/{b}" for a, b in NAME_PAIRS)
        + f"); variables present: {sorted(str(k) for k in ds.variables)}",
    )


def _time_dim(var: xr.DataArray, ds: xr.Dataset) -> str | None:
    for d in var.dims:
        coord = ds.variables.get(d)
        if str(d) in TIME_NAMES:
            return str(d)
        if coord is not None and (coord.attrs.get("axis") == "T" or coord.attrs.get("standard_name") == "time"):
            return str(d)
    return None


def _z_dim(var: xr.DataArray, ds: xr.Dataset) -> str | None:
    rest = [str(d) for d in var.dims[:-2] if str(d) != _time_dim(var, ds)]
    if not rest:
        return None
    if len(rest) > 1:
        raise RomsError(
            ds.encoding.get("source", "<dataset>"),
            f"{var.name!r} has dims {var.dims}: more than one "
            "non-horizontal dimension besides time (an ensemble member dimension is read by member)",
        )
    return rest[0]


def level_depths(ds: xr.Dataset, zdim: str, source: object) -> NDArray[np.float64]:
    """Depths (m, positive down) of the levels along ``zdim``, from its ``positive`` attribute,
    else its standard name, else its sign (all values <= 0 are heights)."""
    if zdim not in ds.variables:
        raise RomsError(source, f"vertical dimension {zdim!r} has no coordinate values (the levels' depths)")
    var = ds[zdim]
    values = np.asarray(var.values, dtype=np.float64) * length_factor(var, source)
    positive = str(var.attrs.get("positive", "")).strip().lower()
    if positive not in ("up", "down"):
        positive = Z_STANDARD_NAMES.get(str(var.attrs.get("standard_name", "")), "")
    if positive not in ("up", "down"):
        positive = "up" if np.all(values <= 0) and np.any(values < 0) else "down"
    depths = -values if positive == "up" else values
    if not np.all(np.isfinite(depths)):
        raise RomsError(source, f"vertical coordinate {zdim!r} holds non-finite values")
    return depths


def interp_levels(field: NDArray[np.float64], depths: NDArray[np.float64], target: float) -> NDArray[np.float64]:
    """``field`` ``(nz, ny, nx)`` on levels at ``depths`` (m, positive down, any order) at depth
    ``target``: linear between the two levels around it, the shallowest level above it; NaN
    where a needed level is NaN (below the sea floor)."""
    order = np.argsort(depths)
    d = depths[order]
    f = field[order]
    if target <= d[0]:
        return f[0]
    k = int(np.searchsorted(d, target, side="right")) - 1
    if d[k] == target or k == len(d) - 1:
        return f[k]
    w = (target - d[k]) / (d[k + 1] - d[k])
    return (1.0 - w) * f[k] + w * f[k + 1]


def water_mask(ds: xr.Dataset, dims: tuple[str, str], source: object) -> tuple[NDArray[np.bool_] | None, str]:
    """Water (True) from a mask variable on ``dims`` and the rule used, or ``(None, "")``."""
    for name, var in ds.variables.items():
        sn = str(var.attrs.get("standard_name", ""))
        if tuple(var.dims) == dims and sn in ("sea_binary_mask", "land_binary_mask"):
            values = np.nan_to_num(np.asarray(var.values, dtype=np.float64)) > 0.5
            return (values if sn == "sea_binary_mask" else ~values), f"{name} ({sn})"
    for name in MASK_NAMES:
        if name not in ds.variables or tuple(ds[name].dims) != dims:
            continue
        var = ds[name]
        values = np.nan_to_num(np.asarray(var.values, dtype=np.float64))
        water_value = _water_value(var)
        return np.isclose(values, water_value), f"{name} ({water_value:g} = water)"
    return None, ""


def _water_value(var: xr.DataArray) -> float:
    """The mask value meaning water: from ``option_N``/``flag_values`` + ``flag_meanings``, else 1."""
    for key, text in var.attrs.items():
        if str(key).startswith("option_") and str(text).strip().lower() in ("water", "sea", "ocean", "wet"):
            try:
                return float(str(key).split("_", 1)[1])
            except ValueError:
                continue
    meanings = str(var.attrs.get("flag_meanings", "")).lower().split()
    values = np.ravel(var.attrs.get("flag_values", []))
    for meaning, value in zip(meanings, values, strict=False):
        if meaning in ("water", "sea", "ocean", "wet", "sea_water"):
            return float(value)
    if str(var.name).lower() in ("lsm", "landmask", "land_mask"):
        return 0.0
    return 1.0


def _circular_mean_deg(lon: NDArray[np.float64]) -> float:
    r = np.deg2rad(lon)
    return float(np.rad2deg(np.arctan2(np.mean(np.sin(r)), np.mean(np.cos(r)))))


class CfReader:
    """CF gridded currents (1-D or 2-D lon/lat, or a projected grid with a ``grid_mapping``)."""

    name = "cf"
    description = (
        "CF gridded currents: eastward_/northward_sea_water_velocity, uo/vo, water_u/water_v, "
        "x_/y_sea_water_velocity on a grid_mapping; z-levels"
    )

    def detect(self, ds: xr.Dataset) -> str | None:
        try:
            un, vn, along = velocity_pair(ds, "<detect>")
        except RomsError:
            return None
        how = "along the grid's axes" if along else "east/north"
        return f"CF currents {un}/{vn} ({how})"

    def prepare(self, ds: xr.Dataset, name: str) -> xr.Dataset:
        un, _, _ = velocity_pair(ds, name)
        tdim = _time_dim(ds[un], ds)
        if tdim is not None and tdim not in TIME_NAMES:
            ds = ds.rename({tdim: "time"})
        return ds

    def scan(self, ds: xr.Dataset, name: str) -> Scan:
        un, _, _ = velocity_pair(ds, name)
        grid = horizontal_grid(ds, ds[un], name, compare=False)
        return record_times(ds, ds[un], name), grid.lon, grid.lat

    def read_records(
        self, ds: xr.Dataset, name: str, depth: float, indices: Sequence[int], times: NDArray[np.datetime64]
    ) -> Layer:
        un, vn, along_axes = velocity_pair(ds, name)
        uvar, vvar = ds[un], ds[vn]
        if uvar.dims != vvar.dims:
            raise RomsError(name, f"{un!r} has dims {uvar.dims} but {vn!r} has {vvar.dims}; expected the same grid")
        hdims = (str(uvar.dims[-2]), str(uvar.dims[-1]))
        grid = horizontal_grid(ds, uvar, name)
        zdim = _z_dim(uvar, ds)
        depths = None
        if zdim is None and depth > 0:
            raise RomsError(name, f"{un}/{vn} have no vertical dimension (one layer); depth must be 0 m, got {depth} m")
        if zdim is not None:
            depths = level_depths(ds, zdim, name)
            if depth > depths.max():
                raise RomsError(name, f"depth {depth} m is below the deepest level {depths.max():g} m of {un!r}")
        fu, fv = velocity_factor(uvar, name), velocity_factor(vvar, name)
        tax = time_axis(uvar)

        def record(var: xr.DataArray, k: int, factor: float) -> NDArray[np.float64]:
            sel = var.isel({tax: k}) if tax is not None else var
            if zdim is not None:
                sel = sel.transpose(zdim, *hdims)
                return interp_levels(np.asarray(sel.values, dtype=np.float64) * factor, depths, depth)
            return np.asarray(sel.transpose(*hdims).values, dtype=np.float64) * factor

        u = np.stack([record(uvar, int(k), fu) for k in indices])
        v = np.stack([record(vvar, int(k), fv) for k in indices])
        if along_axes:
            u, v = _to_east_north(u, v, grid)
        water, mask_rule = water_mask(ds, hdims, name)
        missing = ~np.any(np.isfinite(u) & np.isfinite(v), axis=0)
        land = missing if water is None else (~water | missing)
        if land.all():
            raise RomsError(name, f"no water at depth {depth} m: {un}/{vn} are missing on every cell")
        u = np.where(land[None], np.nan, u)
        v = np.where(land[None], np.nan, v)
        speed = float(np.nanmax(np.hypot(u, v)))
        if speed > MAX_SPEED_MS:
            raise RomsError(
                name,
                f"velocities {un}/{vn} up to {speed:.3g} m/s exceed {MAX_SPEED_MS:g} m/s (units {uvar.attrs.get('units')!r}): "
                "the units attribute is wrong or fill values are not marked",
            )
        proj = LocalProjection(lon0=_circular_mean_deg(grid.lon), lat0=float(np.mean(grid.lat)))
        x, y = proj.forward(grid.lon, grid.lat)
        attrs = {
            "velocity": f"{un}/{vn}",
            "vertical": zdim or "surface",
            "time_sampling": time_sampling(ds, uvar),
            "grid": grid.kind,
            "land": mask_rule or "missing values",
            "rotation": "grid axes to east/north" if along_axes else "none (east/north)",
        }
        if grid.crs:
            attrs["crs"] = grid.crs
        if grid.note:
            attrs["note"] = grid.note
        return Layer(
            lon=grid.lon,
            lat=grid.lat,
            x=x,
            y=y,
            dx=grid.dx,
            dy=grid.dy,
            u=u,
            v=v,
            land=land,
            times=np.asarray(times, dtype="datetime64[s]").reshape(-1),
            depth=depth,
            projection=proj,
            source=name,
            attrs=attrs,
        )


def _to_east_north(
    u: NDArray[np.float64], v: NDArray[np.float64], grid: Grid
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Components along the grid's +X/+Y axes ``(nt, ny, nx)`` to east/north."""
    east = u * grid.x_axis[0] + v * grid.y_axis[0]
    north = u * grid.x_axis[1] + v * grid.y_axis[1]
    return east, north


CF = CfReader()

__all__ = ["CF", "CfReader", "interp_levels", "level_depths", "velocity_pair", "water_mask"]
