"""Ensemble forecasts: a member dimension (``ensemble_member``, ``realization``) read as members.

A file whose velocities carry a member dimension holds ``K`` forecasts of the same times on one
grid. :func:`member_dimension` finds it (by name, or a coordinate with the CF standard name
``realization``); :func:`select_member` keeps one member, noting which in the dataset's
attributes so the layer read from it records ``member``, ``members`` and ``member_dim``.
"""

from __future__ import annotations

import xarray as xr

from driftloc.errors import RomsError

#: dimension names read as an ensemble's members
MEMBER_DIMS = ("ensemble_member", "realization", "member", "ensemble", "ens", "number")
#: dataset attributes :func:`select_member` sets (prefixed: a file's own attributes are kept apart)
_KEYS = {"member": "driftloc_member", "members": "driftloc_members", "member_dim": "driftloc_member_dim"}


def member_dimension(ds: xr.Dataset) -> tuple[str, int] | None:
    """The member dimension of ``ds`` and its length, or ``None`` for a single forecast.

    A dimension counts when it is named in :data:`MEMBER_DIMS` or its coordinate variable has
    ``standard_name: realization``, and some variable with more than that dimension uses it.
    """
    used = {str(d) for var in ds.data_vars.values() if var.ndim >= 3 for d in var.dims}
    for dim in ds.dims:
        name = str(dim)
        if name not in used:
            continue
        coord = ds.variables.get(name)
        by_name = name in MEMBER_DIMS
        by_standard_name = coord is not None and coord.attrs.get("standard_name") == "realization"
        if by_name or by_standard_name:
            return name, int(ds.sizes[name])
    return None


def select_member(ds: xr.Dataset, source: object, member: int | None) -> xr.Dataset:
    """``ds`` reduced to one member (``None``: member 0) of its member dimension, if it has one.

    Raises:
        RomsError: ``member`` is given for a file without members, or is out of range.
    """
    found = member_dimension(ds)
    if found is None:
        if member not in (None, 0):
            raise RomsError(source, f"member {member} asked for, but the file has no ensemble member dimension")
        return ds
    dim, n = found
    k = 0 if member is None else int(member)
    if not 0 <= k < n:
        raise RomsError(source, f"member {k} is out of range: the file holds {n} members along {dim!r}")
    out = ds.isel({dim: k})
    out.attrs = {**ds.attrs, _KEYS["member"]: str(k), _KEYS["members"]: str(n), _KEYS["member_dim"]: dim}
    return out


def member_attrs(ds: xr.Dataset) -> dict[str, str]:
    """``member``, ``members`` and ``member_dim`` of a dataset :func:`select_member` reduced."""
    return {key: str(ds.attrs[attr]) for key, attr in _KEYS.items() if attr in ds.attrs}
