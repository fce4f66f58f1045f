"""A model's flow regions as GeoJSON, for clients that draw maps without outside tiles: one
MultiPolygon per attractor, domain of attraction and boundary region plus one for the excluded
points (land and littoral band: the coastline), and every water cell as a Polygon with its
absorption probabilities. With the model's metastable regions (model format 2) also a
``metastable`` layer: one MultiPolygon per metastable region (and one for the transition zone)
with its retention, residence and exit figures, and each cell's metastable region and 7-day exit
probability. Geometry from :mod:`driftloc.geometry`; rendered once per loaded model."""

from __future__ import annotations

import json
import threading
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from driftloc.analysis import Groups, Metastable
from driftloc.analysis.metastable import EXIT_7D
from driftloc.cells import CellGrid
from driftloc.geometry import corner_lonlat, mirrored, multipolygon
from driftloc.model import Model

#: decimal places of the coordinates (1e-6 degrees is about 0.1 m)
COORD_DECIMALS = 6
EXCLUDED = "excluded"
#: the domicile / absorption key of leaving the domain through an open edge
OUTSIDE = "outside"
#: the metastable layer's feature for the cells of no region
TRANSITION = "transition"


# ------------------------------------------------------------------------------ regions


@dataclass(frozen=True)
class Region:
    label: str
    kind: str
    domiciles: tuple[int, ...]  #: 0-based attractor indices
    mask: NDArray[np.bool_]  #: (ny, nx)
    cells: NDArray[np.int64]  #: cell ids (empty for the excluded region)
    leaves: bool = False  #: its cells can also leave the domain through an open edge


def regions_of(grid: CellGrid, groups: Groups) -> list[Region]:
    """Attractors, then transient groups (the order of :meth:`Groups.summary`), then the excluded
    points; empty ones left out."""
    ids = grid.id_map
    water = ids >= 0
    attractor = np.where(water, groups.attractor[np.maximum(ids, 0)], -1)
    group = np.where(water, groups.group[np.maximum(ids, 0)], -1)
    out: list[Region] = []
    for a in range(groups.n_attractors):
        mask = attractor == a
        out.append(Region(f"B_{a + 1}", "attractor", (a,), mask, ids[mask]))
    for t, tg in enumerate(groups.transient_groups):
        mask = group == t
        out.append(Region(tg.label, tg.kind, tg.domiciles, mask, ids[mask], tg.leaves))
    out.append(Region(EXCLUDED, EXCLUDED, (), ~water, np.zeros(0, dtype=np.int64)))
    return [r for r in out if r.mask.any()]


def _mean_absorption(groups: Groups, cells: NDArray[np.int64]) -> dict[str, float]:
    """Mean probability over ``cells`` of ending in each attractor, and (open edges) of leaving
    the domain, as ``"outside"``."""
    if groups.absorption is None or cells.size == 0:
        return {}
    mean = np.asarray(sp.csr_matrix(groups.absorption)[cells].mean(axis=0)).ravel()
    out = {f"B_{a + 1}": round(float(p), 6) for a, p in enumerate(mean)}
    if groups.exit_probability is not None and groups.exit_probability[cells].any():
        out[OUTSIDE] = round(float(groups.exit_probability[cells].mean()), 6)
    return out


def _multipolygon(mask: NDArray[np.bool_], lon: NDArray[np.float64], lat: NDArray[np.float64], flip: bool) -> dict[str, Any]:
    """The outline of the ``(ny, nx)`` cells of ``mask`` as a GeoJSON MultiPolygon."""
    return multipolygon(mask, lon, lat, flip, COORD_DECIMALS)


def metastable_layer(model: Model) -> dict[str, Any] | None:
    """The model's metastable regions (or coherent sets) as a GeoJSON FeatureCollection: one
    MultiPolygon Feature per region (``id`` 1..k; ``label`` ``M<id>``, ``cells``, ``area_km2``,
    ``retention`` per step, ``retention_day``, ``residence_days`` (``None``: never left),
    ``exit_probability`` within ``1d`` / ``7d`` / ``30d``, ``outside``: the region holds the open
    chain's outside state, its water drains out of the domain) and one (``id`` ``"transition"``) for
    the transition zone when it has cells; ``None`` when the model has no metastable regions."""
    ms = model.metastable
    if ms is None:
        return None
    grid = model.chain.grid
    lon, lat = corner_lonlat(grid)
    flip = mirrored(lon, lat)
    ids = grid.id_map
    water = ids >= 0
    label = np.where(water, ms.label[np.maximum(ids, 0)], -2)  # -2: land, -1: transition zone
    features = []
    for r in ms.regions:
        features.append(
            {
                "type": "Feature",
                "id": r.id,
                "geometry": _multipolygon(label == r.id - 1, lon, lat, flip),
                "properties": {
                    "label": f"M{r.id}",
                    "kind": "metastable" if ms.method == "metastable" else "coherent",
                    "cells": r.cells,
                    "area_km2": round(r.area_km2, 3),
                    "retention": round(r.retention, 6),
                    "retention_day": round(r.retention_day, 6),
                    "residence_days": None if r.residence_days is None else round(r.residence_days, 3),
                    "exit_probability": {key: round(p, 6) for key, p in r.exit_probability.items()},
                    "outside": r.outside,
                },
            }
        )
    zone = label == -1
    if zone.any():
        features.append(
            {
                "type": "Feature",
                "id": TRANSITION,
                "geometry": _multipolygon(zone, lon, lat, flip),
                "properties": {"label": TRANSITION, "kind": TRANSITION, "cells": int(zone.sum())},
            }
        )
    return {"type": "FeatureCollection", "method": ms.method, "k": ms.k, "features": features}


def _cell_metastable(ms: Metastable | None) -> tuple[list[int | None], list[float | None]]:
    """Per cell: its metastable region id (``None``: transition zone) and 7-day exit probability
    (all ``None`` without metastable regions)."""
    if ms is None:
        return [], []
    ids = [int(v) + 1 if v >= 0 else None for v in ms.label.tolist()]
    return ids, np.round(ms.exit_within[EXIT_7D].astype(np.float64), 6).tolist()


def regions_geojson(model: Model) -> dict[str, Any]:
    """The model's regions as a GeoJSON FeatureCollection (one MultiPolygon Feature per region
    with ``label``, ``kind``, ``cells``, ``domiciles`` and mean ``absorption`` by attractor), and
    the metastable regions as the foreign member ``metastable`` (:func:`metastable_layer`,
    ``null`` for a model without them)."""
    grid, groups = model.chain.grid, model.groups
    lon, lat = corner_lonlat(grid)
    flip = mirrored(lon, lat)
    features = []
    for region in regions_of(grid, groups):
        features.append(
            {
                "type": "Feature",
                "id": region.label,
                "geometry": _multipolygon(region.mask, lon, lat, flip),
                "properties": {
                    "label": region.label,
                    "kind": region.kind,
                    "cells": int(region.mask.sum()),
                    "domiciles": [f"B_{d + 1}" for d in region.domiciles] + ([OUTSIDE] if region.leaves else []),
                    "absorption": _mean_absorption(groups, region.cells),
                },
            }
        )
    return {
        "type": "FeatureCollection",
        "model_id": model.meta.model_id,
        "bbox": [round(float(v), COORD_DECIMALS) for v in (lon.min(), lat.min(), lon.max(), lat.max())],
        "attractors": [f"B_{a + 1}" for a in range(groups.n_attractors)],
        "features": features,
        "metastable": metastable_layer(model),
    }


def cells_geojson(model: Model) -> dict[str, Any]:
    """Every water cell as a GeoJSON Polygon Feature (``id`` the cell id) with its ``label``,
    ``kind``, ``absorption`` (the attractors it may end in, with their probabilities), expected
    ``time_to_absorption`` in steps, and its ``metastable_region`` (id; ``None`` in the
    transition zone) and ``exit_7d`` (probability of leaving the domain within 7 days; both
    ``None`` for a model without metastable regions)."""
    grid, groups = model.chain.grid, model.groups
    lon, lat = corner_lonlat(grid)
    r, c = grid.iy, grid.ix
    rows = np.stack([r, r, r + 1, r + 1, r], axis=1)  # counter-clockwise in (col, row)
    cols = np.stack([c, c + 1, c + 1, c, c], axis=1)
    rings = np.round(np.stack([lon[rows, cols], lat[rows, cols]], axis=-1), COORD_DECIMALS)
    if mirrored(lon, lat):
        rings = rings[:, ::-1]
    absorption = sp.csr_matrix(groups.absorption) if groups.absorption is not None else None
    ttl = groups.time_to_absorption
    ms_ids, ms_exit = _cell_metastable(model.metastable)
    features = []
    for cell, ring in enumerate(rings.tolist()):
        if absorption is not None:
            lo, hi = absorption.indptr[cell], absorption.indptr[cell + 1]
            probs = {
                f"B_{a + 1}": round(float(v), 6)
                for a, v in zip(absorption.indices[lo:hi], absorption.data[lo:hi], strict=True)
            }
        else:
            probs = {}
        if groups.exit_probability is not None and groups.exit_probability[cell] > 0:
            probs[OUTSIDE] = round(float(groups.exit_probability[cell]), 6)
        features.append(
            {
                "type": "Feature",
                "id": cell,
                "geometry": {"type": "Polygon", "coordinates": [ring]},
                "properties": {
                    "label": groups.label_of(cell),
                    "kind": groups.kind_of(cell),
                    "absorption": probs,
                    "time_to_absorption": None if ttl is None else round(float(ttl[cell]), 3),
                    "metastable_region": ms_ids[cell] if ms_ids else None,
                    "exit_7d": ms_exit[cell] if ms_exit else None,
                },
            }
        )
    return {
        "type": "FeatureCollection",
        "model_id": model.meta.model_id,
        "attractors": [f"B_{a + 1}" for a in range(groups.n_attractors)],
        "features": features,
    }


# ------------------------------------------------------------------------------ cache

_rendered: weakref.WeakKeyDictionary[Model, dict[str, bytes]] = weakref.WeakKeyDictionary()
_lock = threading.Lock()


def _cached(model: Model, build: Callable[[Model], dict[str, Any]]) -> bytes:
    """``build(model)`` serialised, once per loaded model (kept while the model stays in the
    service's model cache)."""
    with _lock:
        hit = _rendered.get(model, {}).get(build.__name__)
    if hit is None:
        hit = json.dumps(build(model), separators=(",", ":")).encode()
        with _lock:
            _rendered.setdefault(model, {})[build.__name__] = hit
    return hit


def regions_json(model: Model) -> bytes:
    """:func:`regions_geojson` as JSON bytes (cached)."""
    return _cached(model, regions_geojson)


def cells_json(model: Model) -> bytes:
    """:func:`cells_geojson` as JSON bytes (cached)."""
    return _cached(model, cells_geojson)
