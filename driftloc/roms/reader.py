"""Read chosen records of one opened ROMS dataset into a :class:`~driftloc.layer.Layer`.

Order of work per record: unpack (xarray's CF decoding: ``scale_factor``, ``add_offset``,
``_FillValue``), convert to m/s by ``units``, mask faces (land values need not be NaN), average
to rho points, interpolate to the layer depth, rotate by ``angle`` to east/north, mask with
``mask_rho``. Every problem raises :class:`~driftloc.errors.RomsError` naming the file and the
variable.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from driftloc.errors import RomsError
from driftloc.geo import LocalProjection
from driftloc.layer import Layer, cell_sizes_from_positions
from driftloc.roms.staggering import FaceLayout, face_layout, face_mask, rho_mask, to_rho
from driftloc.roms.times import time_axis, time_sampling
from driftloc.roms.units import angle_radians, velocity_factor
from driftloc.roms.vertical import interp_in_z, s_level_heights, vertical_axis

#: candidate (u, v) variable pairs, in order of preference, and whether they are already east/north
VELOCITY_PAIRS: tuple[tuple[str, str, bool], ...] = (
    ("u", "v", False),
    ("u_sur", "v_sur", False),
    ("u_eastward", "v_northward", True),
    ("u_sur_eastward", "v_sur_northward", True),
)
#: faster than any ocean current: larger values mean wrong units or unmarked fill values
MAX_SPEED_MS = 20.0


def find_velocity(ds: xr.Dataset, source: object) -> tuple[str, str, bool]:
    """Names of the (u, v) pair to read and whether they are already east/north."""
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


def check_rho_grid(ds: xr.Dataset, source: object) -> tuple[str, str]:
    """The rho dimensions ``(eta, xi)``, after checking coordinates and mask exist and agree."""
    for name in ("lon_rho", "lat_rho", "mask_rho"):
        if name not in ds.variables:
            what = "land mask" if name == "mask_rho" else "rho-point coordinates"
            raise RomsError(source, f"missing {name!r} ({what}); a separate grid file is given with --grid FILE")
    dims = ds["mask_rho"].dims
    if len(dims) != 2:
        raise RomsError(source, f"'mask_rho' has dims {dims}, expected 2 horizontal dims")
    for name in ("lon_rho", "lat_rho"):
        if ds[name].dims != dims:
            raise RomsError(source, f"{name!r} has dims {ds[name].dims}, but 'mask_rho' has {dims}")
    ny, nx = (int(ds.sizes[d]) for d in dims)
    if ny < 2 or nx < 2:
        raise RomsError(source, f"rho grid is {ny}x{nx}; need at least 2x2 cells")
    return str(dims[0]), str(dims[1])


def _record(var: xr.DataArray, k: int) -> NDArray[np.float64]:
    tax = time_axis(var)
    return np.asarray((var.isel({tax: k}) if tax is not None else var).values, dtype=np.float64)


def read_records(
    ds: xr.Dataset,
    name: str,
    depth: float,
    indices: Sequence[int],
    times: NDArray[np.datetime64],
) -> Layer:
    """Records ``indices`` of ``ds`` (times ``times``, one per index) at ``depth`` metres (positive
    down) as a Layer: ``u, v`` of shape ``(len(indices), ny, nx)`` in m/s east/north, NaN on land.

    ``name`` is the file named in errors and stored as the layer's source.
    """
    rho_dims = check_rho_grid(ds, name)
    ny, nx = (int(ds.sizes[d]) for d in rho_dims)
    un, vn, geographic = find_velocity(ds, name)
    uvar, vvar = ds[un], ds[vn]
    for var in (uvar, vvar):
        if var.ndim < 2 or var.ndim > 4:
            raise RomsError(name, f"{var.name!r} has dims {var.dims}; expected (time, [level,] eta, xi)")
    mask = rho_mask(ds)
    if not mask.any():
        raise RomsError(name, "mask_rho marks every cell as land")
    layouts: list[tuple[xr.DataArray, FaceLayout, NDArray[np.bool_], float]] = []
    for var, comp in ((uvar, "u"), (vvar, "v")):
        layout = face_layout(ds, var, comp, rho_dims, name)  # type: ignore[arg-type]
        shape = (int(var.shape[-2]), int(var.shape[-1]))
        layouts.append((var, layout, face_mask(ds, layout, mask, shape), velocity_factor(var, name)))

    zaxis = vertical_axis(uvar)
    if zaxis is None and depth > 0:
        raise RomsError(name, f"file holds a single (surface) layer of {un}/{vn}; depth must be 0 m, got {depth} m")
    zeta_var = None
    if zaxis is not None and zaxis.startswith("s_rho") and "zeta" in ds.variables and time_axis(ds["zeta"]):
        zeta_var = ds["zeta"]
    zvals = None
    if zaxis is not None and not zaxis.startswith("s_rho"):
        if zaxis not in ds.variables:
            raise RomsError(name, f"vertical dim {zaxis!r} of {un!r} has no coordinate values (depths in metres)")
        zvals = np.abs(np.asarray(ds[zaxis].values, dtype=np.float64))
        if depth > zvals.max():
            raise RomsError(name, f"depth {depth} m is below the deepest level {zvals.max()} m of {un!r}")

    us, vs = [], []
    deep_land = np.zeros((ny, nx), dtype=bool)
    for k in indices:
        ur, vr = (to_rho(_record(var, k) * factor, fmask, layout) for var, layout, fmask, factor in layouts)
        if zaxis is not None and zaxis.startswith("s_rho"):
            zeta = None if zeta_var is None else _record(zeta_var, k)[None]
            z = s_level_heights(ds, zeta, name)
            ur = interp_in_z(ur[None], z, -depth)[0]
            vr = interp_in_z(vr[None], z, -depth)[0]
            total = np.asarray(ds["h"].values, dtype=np.float64) + (0.0 if zeta is None else np.nan_to_num(zeta[0]))
            deep_land |= total < depth
        elif zvals is not None:
            order = np.argsort(-zvals)  # deepest first, so heights increase along the axis
            zz = -zvals[order][None, :, None, None]
            ur = interp_in_z(ur[order][None], zz, -depth)[0]
            vr = interp_in_z(vr[order][None], zz, -depth)[0]
            deep_land |= ~(np.isfinite(ur) & np.isfinite(vr))
        us.append(ur)
        vs.append(vr)
    u = np.stack(us)
    v = np.stack(vs)
    if "angle" in ds.variables and not geographic:
        ang = angle_radians(ds["angle"], name)
        if ang.shape != (ny, nx):
            raise RomsError(name, f"'angle' has shape {ang.shape}, expected {(ny, nx)}")
        ca, sa = np.cos(ang), np.sin(ang)
        u, v = u * ca - v * sa, u * sa + v * ca
    elif not geographic:
        warnings.warn(f"{name}: no 'angle' variable; assuming the grid is aligned east/north", stacklevel=3)

    land = ~mask | deep_land
    if land.all():
        raise RomsError(name, f"no water at depth {depth} m: the water column is shallower than the layer everywhere")
    u = np.where(land[None], np.nan, u)
    v = np.where(land[None], np.nan, v)
    finite = np.isfinite(u) & np.isfinite(v)
    if not finite[:, ~land].any():
        raise RomsError(name, f"velocity {un}/{vn} is NaN on every water cell at depth {depth} m")
    speed = float(np.nanmax(np.hypot(u, v)))
    if speed > MAX_SPEED_MS:
        units = ", ".join(f"{var.name} {var.attrs.get('units', '(none)')!r}" for var, *_ in layouts)
        raise RomsError(
            name,
            f"velocities {un}/{vn} up to {speed:.3g} m/s exceed {MAX_SPEED_MS:g} m/s (units {units}): "
            "the units attribute is wrong or fill values are not marked",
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
        times=np.asarray(times, dtype="datetime64[s]").reshape(-1),
        depth=depth,
        projection=proj,
        source=name,
        attrs={
            "velocity": f"{un}/{vn}",
            "vertical": zaxis or "surface",
            "time_sampling": time_sampling(ds, uvar),
            "u_faces": layouts[0][1].rule,
            "v_faces": layouts[1][1].rule,
        },
    )
