"""The horizontal grid of CF gridded currents: cell positions, the directions of the grid's axes
on the ground, and cell sizes.

Three kinds of grid, tried in this order for the velocity's last two dimensions ``(Y, X)``:

* a projected grid: the velocity names a ``grid_mapping`` variable; its CRS (``crs_wkt``, else a
  ``proj4_string``/``proj4``, which state the earth's shape, else the CF grid-mapping attributes)
  through pyproj, with 1-D ``X``/``Y``
  coordinates (``projection_x/y_coordinate``, in m or km). Longitude and latitude are computed
  from the projection; where the file also holds lon/lat arrays that disagree by more than a
  quarter cell, a warning says by how much (the projection is used);
* 1-D ``latitude``/``longitude`` coordinates (a regular lon/lat grid);
* 2-D ``latitude``/``longitude`` variables (named by ``coordinates`` or by standard name).

Longitudes are returned in [-180, 180) (a 0..360 grid's 235 E is -125).

The axes' directions (unit vectors east/north of the ``+X`` and ``+Y`` axes at every cell) rotate
velocities given along the grid's axes (``x_/y_sea_water_velocity``) to east/north: on a
projected grid from the projection one metre along each axis, otherwise from the lon/lat arrays'
differences. Cell sizes are great-circle distances between neighbouring cells (metres).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from driftloc.errors import RomsError
from driftloc.geo import EARTH_RADIUS_M, haversine_m
from driftloc.roms.units import length_factor

LAT_NAMES = ("latitude", "lat", "nav_lat", "lat_rho", "y_lat")
LON_NAMES = ("longitude", "lon", "nav_lon", "lon_rho", "x_lon")
#: file lon/lat farther than this fraction of a cell from the projection's positions are reported
_MAX_POSITION_MISFIT = 0.25


@dataclass(frozen=True)
class Grid:
    """Positions and axis directions of a CF grid.

    Attributes:
        lon, lat: ``(ny, nx)`` float64 degrees east / north of the cells.
        x_axis, y_axis: ``(2, ny, nx)`` float64 unit vectors (east, north components) of the
            grid's ``+X`` and ``+Y`` axes on the ground.
        dx, dy: ``(ny, nx)`` float64 cell sizes in metres along X and Y.
        kind: ``"projected"``, ``"lonlat-1d"`` or ``"lonlat-2d"``.
        crs: the grid mapping as given (PROJ string or WKT; projected grids), else ``""``.
        note: what the reader noticed (e.g. the file's lon/lat disagreeing with the projection).
    """

    lon: NDArray[np.float64]
    lat: NDArray[np.float64]
    x_axis: NDArray[np.float64]
    y_axis: NDArray[np.float64]
    dx: NDArray[np.float64]
    dy: NDArray[np.float64]
    kind: str
    crs: str = ""
    note: str = ""


def _find(ds: xr.Dataset, names: tuple[str, ...], standard_name: str, dims: tuple[str, ...]) -> xr.DataArray | None:
    for name, var in ds.variables.items():
        if var.attrs.get("standard_name") == standard_name and tuple(var.dims) == dims:
            return ds[name]
    for n in names:
        if n in ds.variables and tuple(ds[n].dims) == dims:
            return ds[n]
    return None


def _axis_coordinate(ds: xr.Dataset, dim: str, source: object) -> NDArray[np.float64]:
    if dim not in ds.variables:
        raise RomsError(source, f"projected grid: dimension {dim!r} has no coordinate values")
    var = ds[dim]
    return np.asarray(var.values, dtype=np.float64) * length_factor(var, source)


def _crs(mapping: xr.DataArray, source: object):  # noqa: ANN202 - pyproj.CRS, imported lazily
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    attrs = dict(mapping.attrs)
    tries = []
    if attrs.get("crs_wkt"):
        tries.append(lambda: CRS.from_wkt(str(attrs["crs_wkt"])))
    for key in ("proj4_string", "proj4", "proj4text", "proj_string"):  # explicit about the earth's shape
        if attrs.get(key):
            tries.append(lambda key=key: CRS.from_proj4(str(attrs[key])))
    if attrs.get("grid_mapping_name"):
        tries.append(lambda: CRS.from_cf(attrs))
    errors = []
    for attempt in tries:
        try:
            return attempt()
        except (CRSError, ValueError, KeyError) as exc:
            errors.append(str(exc))
    raise RomsError(
        source,
        f"grid mapping {mapping.name!r} gives no usable projection (no crs_wkt, CF attributes or proj4 string"
        + (f": {'; '.join(errors)}" if errors else "")
        + ")",
    )


def _unit_east_north(
    lon0: NDArray[np.float64], lat0: NDArray[np.float64], lon1: NDArray[np.float64], lat1: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``(2, ...)`` unit vector (east, north) from point 0 towards the nearby point 1."""
    dlon = np.deg2rad((lon1 - lon0 + 180.0) % 360.0 - 180.0)
    east = dlon * np.cos(np.deg2rad(0.5 * (lat0 + lat1)))
    north = np.deg2rad(lat1 - lat0)
    norm = np.hypot(east, north)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.stack([east / norm, north / norm])


def _cell_sizes(lon: NDArray[np.float64], lat: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Great-circle sizes (m) along axis 1 and axis 0: half the distance between a cell's two
    neighbours (one-sided at the edges)."""

    def along(axis: int) -> NDArray[np.float64]:
        n = lon.shape[axis]
        if n < 2:
            return np.full(lon.shape, np.nan)
        a = np.moveaxis(lon, axis, -1)
        b = np.moveaxis(lat, axis, -1)
        step = haversine_m(a[..., :-1], b[..., :-1], a[..., 1:], b[..., 1:])
        out = np.empty(a.shape)
        out[..., 0] = step[..., 0]
        out[..., -1] = step[..., -1]
        out[..., 1:-1] = 0.5 * (step[..., :-1] + step[..., 1:])
        return np.moveaxis(out, -1, axis)

    dx, dy = along(1), along(0)
    return np.where(np.isfinite(dx), dx, dy), np.where(np.isfinite(dy), dy, dx)


def _projected(ds: xr.Dataset, var: xr.DataArray, mapping: xr.DataArray, source: object, compare: bool) -> Grid:
    from pyproj import Transformer

    ydim, xdim = (str(d) for d in var.dims[-2:])
    crs = _crs(mapping, source)
    xs, ys = _axis_coordinate(ds, xdim, source), _axis_coordinate(ds, ydim, source)
    if crs.is_geographic:  # rotated pole and the like: axis coordinates in degrees
        xs, ys = np.asarray(ds[xdim].values, dtype=np.float64), np.asarray(ds[ydim].values, dtype=np.float64)
    to_lonlat = Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True)
    X, Y = np.meshgrid(xs, ys)
    lon, lat = (np.asarray(a, dtype=np.float64) for a in to_lonlat.transform(X, Y))
    if not (np.isfinite(lon).all() and np.isfinite(lat).all()):
        raise RomsError(
            source, f"grid mapping {mapping.name!r} maps some {xdim}/{ydim} points to no longitude/latitude"
        )
    step = 1e-5 if crs.is_geographic else 1.0  # one metre (or a metre's worth of degrees) along each axis
    lon_x, lat_x = to_lonlat.transform(X + step, Y)
    lon_y, lat_y = to_lonlat.transform(X, Y + step)
    x_axis = _unit_east_north(lon, lat, np.asarray(lon_x), np.asarray(lat_x))
    y_axis = _unit_east_north(lon, lat, np.asarray(lon_y), np.asarray(lat_y))
    dx, dy = _cell_sizes(lon, lat)
    note = _compare_positions(ds, var, lon, lat, dx, dy, source) if compare else ""
    return Grid(lon, lat, x_axis, y_axis, dx, dy, "projected", crs.srs, note)


def _compare_positions(
    ds: xr.Dataset,
    var: xr.DataArray,
    lon: NDArray[np.float64],
    lat: NDArray[np.float64],
    dx: NDArray[np.float64],
    dy: NDArray[np.float64],
    source: object,
) -> str:
    """Where the file's own lon/lat arrays lie from the projection's positions (``""`` if close)."""
    dims = tuple(str(d) for d in var.dims[-2:])
    flon = _find(ds, LON_NAMES, "longitude", dims)
    flat = _find(ds, LAT_NAMES, "latitude", dims)
    if flon is None or flat is None:
        return ""
    off = haversine_m(lon, lat, np.asarray(flon.values, dtype=np.float64), np.asarray(flat.values, dtype=np.float64))
    size = float(np.nanmedian(np.sqrt(dx * dy)))
    median = float(np.nanmedian(off))
    if not np.isfinite(median) or median <= _MAX_POSITION_MISFIT * size:
        return ""
    note = (
        f"the file's {flon.name}/{flat.name} lie {median / 1000:.1f} km (median; {np.nanmax(off) / 1000:.1f} km at most) "
        f"from the positions its grid mapping gives the {dims[1]}/{dims[0]} coordinates "
        f"({median / size:.2f} of a cell); the grid mapping is used"
    )
    warnings.warn(f"{source}: {note}", stacklevel=2)
    return note


def _lonlat(ds: xr.Dataset, var: xr.DataArray, source: object) -> Grid:
    ydim, xdim = (str(d) for d in var.dims[-2:])
    lat1 = _find(ds, LAT_NAMES, "latitude", (ydim,))
    lon1 = _find(ds, LON_NAMES, "longitude", (xdim,))
    if lat1 is not None and lon1 is not None:
        lon, lat = np.meshgrid(np.asarray(lon1.values, dtype=np.float64), np.asarray(lat1.values, dtype=np.float64))
        kind = "lonlat-1d"
    else:
        named = str(var.attrs.get("coordinates", "")).split()
        candidates = [ds[n] for n in named if n in ds.variables and tuple(ds[n].dims) == (ydim, xdim)]
        lon2 = next(
            (c for c in candidates if c.attrs.get("standard_name") == "longitude" or str(c.name) in LON_NAMES), None
        )
        lat2 = next(
            (c for c in candidates if c.attrs.get("standard_name") == "latitude" or str(c.name) in LAT_NAMES), None
        )
        lon2 = lon2 if lon2 is not None else _find(ds, LON_NAMES, "longitude", (ydim, xdim))
        lat2 = lat2 if lat2 is not None else _find(ds, LAT_NAMES, "latitude", (ydim, xdim))
        if lon2 is None or lat2 is None:
            raise RomsError(
                source,
                f"no cell positions for {var.name!r} on ({ydim}, {xdim}): no grid_mapping with {xdim}/{ydim} "
                "coordinates, no 1-D latitude/longitude and no 2-D latitude/longitude variables",
            )
        lon = np.asarray(lon2.values, dtype=np.float64)
        lat = np.asarray(lat2.values, dtype=np.float64)
        kind = "lonlat-2d"
    if not (np.isfinite(lon).all() and np.isfinite(lat).all()):
        raise RomsError(source, "longitude/latitude contain non-finite values")
    lon = (lon + 180.0) % 360.0 - 180.0  # 0..360 grids (HYCOM) as degrees east in [-180, 180)
    if np.abs(lat).max() > 90:
        raise RomsError(source, "latitude has values outside [-90, 90]: not degrees")
    x_axis = _axis_directions(lon, lat, axis=1)
    y_axis = _axis_directions(lon, lat, axis=0)
    dx, dy = _cell_sizes(lon, lat)
    return Grid(lon, lat, x_axis, y_axis, dx, dy, kind)


def _axis_directions(lon: NDArray[np.float64], lat: NDArray[np.float64], axis: int) -> NDArray[np.float64]:
    """``(2, ny, nx)`` unit vectors of increasing index along ``axis`` (centred differences)."""
    if lon.shape[axis] < 2:
        out = np.zeros((2, *lon.shape))
        out[0 if axis == 1 else 1] = 1.0
        return out
    dlon = (np.gradient(np.unwrap(lon, period=360.0, axis=axis), axis=axis) + 180.0) % 360.0 - 180.0
    east = np.deg2rad(dlon) * np.cos(np.deg2rad(lat)) * EARTH_RADIUS_M
    north = np.deg2rad(np.gradient(lat, axis=axis)) * EARTH_RADIUS_M
    norm = np.hypot(east, north)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.stack([east / norm, north / norm])


def horizontal_grid(ds: xr.Dataset, var: xr.DataArray, source: object, compare: bool = True) -> Grid:
    """The grid of velocity ``var`` (its last two dims ``(Y, X)``): see the module docs.

    ``compare=False`` skips comparing a projected grid's positions with the file's lon/lat.

    Raises:
        RomsError: no positions can be found, or the grid mapping is unusable.
    """
    ny, nx = (int(s) for s in var.shape[-2:])
    if ny < 2 or nx < 2:
        raise RomsError(source, f"{var.name!r} is on a {ny}x{nx} grid; need at least 2x2 cells")
    mapping_name = str(var.attrs.get("grid_mapping", "")).split(":")[0].strip()
    if mapping_name:
        if mapping_name not in ds.variables:
            raise RomsError(source, f"{var.name!r} names grid_mapping {mapping_name!r}, which the file does not hold")
        mapping = ds[mapping_name]
        if mapping.attrs.get("grid_mapping_name") != "latitude_longitude":
            return _projected(ds, var, mapping, source, compare)
    return _lonlat(ds, var, source)
