"""Small synthetic ROMS datasets with known answers, written to NetCDF by tests."""

from __future__ import annotations

import numpy as np
import xarray as xr


def roms_dataset(
    ny: int = 8,
    nx: int = 10,
    nt: int = 2,
    ns: int = 5,
    angle: float = 0.0,
    h: float = 100.0,
    u_of_z=None,
    v_of_z=None,
    land_cols: int = 2,
    vtransform: int = 2,
) -> xr.Dataset:
    """A C-grid ROMS file: ``u``/``v`` on s-levels, land in the last ``land_cols`` columns.

    ``u_of_z(z)``/``v_of_z(z)`` give grid-relative velocity (m/s) at height z (m, negative down);
    defaults: u = 0.1 + 0.001 z, v = 0.05.
    """
    u_of_z = u_of_z or (lambda z: 0.1 + 0.001 * z)
    v_of_z = v_of_z or (lambda z: 0.05 + 0.0 * z)
    lon = -124.0 + 0.02 * np.arange(nx)[None, :] + np.zeros((ny, 1))
    lat = 44.0 + 0.02 * np.arange(ny)[:, None] + np.zeros((1, nx))
    mask = np.ones((ny, nx))
    if land_cols:
        mask[:, -land_cols:] = 0
    hh = np.full((ny, nx), h)
    s = (np.arange(ns) + 0.5) / ns - 1.0
    cs = s.copy()  # linear stretching
    hc = 10.0
    if vtransform == 2:
        z0 = (hc * s[:, None, None] + hh * cs[:, None, None]) / (hc + hh)
        z = hh * z0  # zeta = 0
    else:
        z = hc * s[:, None, None] + (hh - hc) * cs[:, None, None]
    z = np.broadcast_to(z, (ns, ny, nx))
    urho = u_of_z(z)
    vrho = v_of_z(z)
    u = 0.5 * (urho[:, :, :-1] + urho[:, :, 1:])
    v = 0.5 * (vrho[:, :-1, :] + vrho[:, 1:, :])
    u = np.broadcast_to(u, (nt, *u.shape)).copy()
    v = np.broadcast_to(v, (nt, *v.shape)).copy()
    ds = xr.Dataset(
        {
            "u": (("ocean_time", "s_rho", "eta_u", "xi_u"), u),
            "v": (("ocean_time", "s_rho", "eta_v", "xi_v"), v),
            "zeta": (("ocean_time", "eta_rho", "xi_rho"), np.zeros((nt, ny, nx))),
            "mask_rho": (("eta_rho", "xi_rho"), mask),
            "mask_u": (("eta_u", "xi_u"), mask[:, :-1] * mask[:, 1:]),
            "mask_v": (("eta_v", "xi_v"), mask[:-1, :] * mask[1:, :]),
            "h": (("eta_rho", "xi_rho"), hh),
            "angle": (("eta_rho", "xi_rho"), np.full((ny, nx), angle)),
            "lon_rho": (("eta_rho", "xi_rho"), lon),
            "lat_rho": (("eta_rho", "xi_rho"), lat),
            "Cs_r": (("s_rho",), cs),
            "hc": ((), hc),
            "Vtransform": ((), vtransform),
        },
        coords={
            "s_rho": ("s_rho", s),
            "ocean_time": (
                "ocean_time",
                np.arange(nt) * 3600.0,
                {"units": "seconds since 2020-01-01 00:00:00", "calendar": "gregorian"},
            ),
        },
    )
    return ds


def write(ds: xr.Dataset, path) -> str:
    ds.to_netcdf(path)
    return str(path)
