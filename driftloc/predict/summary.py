"""What an operator reads off a predicted distribution: the most likely cell, the mean position,
the 50 % and 90 % regions with their outline and area, the probability of having left the
domain and the metastable region the mass is in (:class:`Prediction`, :func:`summarise`).

A region is the smallest set of states holding its share of the probability
(:func:`driftloc.hmm.credible_region`) where the states are the water cells and, with open
edges, one state "outside" (cell id -1 in :attr:`Region.cells`): a drifter that has most likely
left is covered by a region holding the outside state, as in a localized track's credible
regions. Areas are km^2 of the water cells; positions degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from driftloc.analysis import Metastable, RegionAt, region_at
from driftloc.cells import CellGrid
from driftloc.geometry import cells_multipolygon
from driftloc.hmm.credible import cell_areas_km2, credible_region
from driftloc.timeline import iso

#: the credible levels every prediction reports
LEVELS: tuple[float, ...] = (0.5, 0.9)


@dataclass(frozen=True, eq=False)
class Region:
    """The smallest set of states holding ``level`` of the probability.

    Attributes:
        level: its probability (0.5, 0.9).
        cells: ``(n,)`` int64 water cell ids by decreasing probability; -1 (last) when the
            outside state is in it.
        area_km2: area of its water cells.
        polygon: GeoJSON MultiPolygon of its water cells (``None`` until asked for: outlining
            costs more than the propagation on a large region).
    """

    level: float
    cells: NDArray[np.int64]
    area_km2: float
    polygon: dict[str, Any] | None = None

    @property
    def includes_outside(self) -> bool:
        return bool(self.cells.size and self.cells[-1] < 0)

    def contains(self, cell: int) -> bool:
        """Whether water cell ``cell`` (or -1: outside) is in the region."""
        return bool(np.any(self.cells == int(cell)))


@dataclass(frozen=True, eq=False)
class Prediction:
    """The predicted distribution at one time and its summaries.

    Attributes:
        time: datetime64[s] UTC it refers to.
        probability: ``(N,)`` float64 over the water cells (sums to ``1 - outside``).
        outside: probability of having left the domain by then.
        most_likely_cell: the water cell of highest probability (-1 when all the mass has
            left); ``most_likely_lon`` / ``most_likely_lat`` its centre in degrees (``None``
            then), ``most_likely_probability`` its mass.
        mean_lon, mean_lat: the mean position over the water cells (the probability-weighted
            mean on the model's local plane), degrees; ``None`` when nothing is left inside.
        regions: one :class:`Region` per level of :data:`LEVELS`.
        metastable: the metastable region of the most likely cell and each region's
            probability under ``probability`` (:func:`driftloc.analysis.region_at`); ``None``
            without regions or with nothing inside.
    """

    time: np.datetime64
    probability: NDArray[np.float64]
    outside: float
    most_likely_cell: int
    most_likely_lon: float | None
    most_likely_lat: float | None
    most_likely_probability: float
    mean_lon: float | None
    mean_lat: float | None
    regions: tuple[Region, ...]
    metastable: RegionAt | None = None

    def region(self, level: float) -> Region:
        """The region of ``level`` (one of :data:`LEVELS`)."""
        for r in self.regions:
            if abs(r.level - level) < 1e-9:
                return r
        raise KeyError(f"no {level:g} region; levels are {[r.level for r in self.regions]}")

    def to_dict(self, cells: bool = True, polygons: bool = False, probabilities: bool = False) -> dict[str, Any]:
        """JSON-ready summaries; ``cells``: with the regions' cell ids, ``polygons``: with their
        outlines (``polygon``, GeoJSON MultiPolygon), ``probabilities``: with the probability
        map as ``{"cells": [...], "p": [...]}`` over the cells of non-zero probability."""
        out: dict[str, Any] = {
            "time": iso(self.time),
            "most_likely": {
                "cell": self.most_likely_cell,
                "lon": self.most_likely_lon,
                "lat": self.most_likely_lat,
                "probability": self.most_likely_probability,
            },
            "mean": None if self.mean_lon is None else {"lon": self.mean_lon, "lat": self.mean_lat},
            "outside_probability": self.outside,
            "regions": [],
            "metastable": None if self.metastable is None else _region_at_dict(self.metastable),
        }
        if probabilities:
            nz = np.flatnonzero(self.probability > 0)
            out["probability"] = {"cells": nz.tolist(), "p": self.probability[nz].tolist()}
        for r in self.regions:
            doc: dict[str, Any] = {
                "level": r.level,
                "area_km2": r.area_km2,
                "n_cells": int((r.cells >= 0).sum()),
                "includes_outside": r.includes_outside,
            }
            if cells:
                doc["cells"] = [int(c) for c in r.cells]
            if polygons:
                doc["polygon"] = r.polygon
            out["regions"].append(doc)
        return out


def _region_at_dict(at: RegionAt) -> dict[str, Any]:
    return {
        "region": at.region,
        "probabilities": {str(k): v for k, v in at.probabilities.items()},
        "transition": at.transition,
        "exit_7d": at.exit_7d,
    }


def region_of(grid: CellGrid, probability: NDArray[np.float64], outside: float, level: float) -> Region:
    """The :class:`Region` of ``level`` over the water cells plus the outside state."""
    p = np.append(np.asarray(probability, dtype=np.float64), max(float(outside), 0.0))
    states = credible_region(p, level)
    n = grid.n
    inside = states[states < n]
    cells = np.append(inside, -1) if inside.size < states.size else inside
    area = float(cell_areas_km2(grid)[inside].sum())
    return Region(level=level, cells=cells.astype(np.int64), area_km2=area)


def with_polygon(grid: CellGrid, region: Region) -> Region:
    """``region`` with its outline (:attr:`Region.polygon`)."""
    inside = region.cells[region.cells >= 0]
    return Region(region.level, region.cells, region.area_km2, cells_multipolygon(grid, inside))


def summarise(
    grid: CellGrid,
    time: np.datetime64,
    probability: NDArray[np.float64],
    outside: float,
    metastable: Metastable | None = None,
    *,
    polygons: bool = True,
    levels: tuple[float, ...] = LEVELS,
) -> Prediction:
    """The :class:`Prediction` of a distribution ``(N,)`` over ``grid``'s water cells and its
    ``outside`` probability at ``time``; ``polygons``: outline the regions."""
    p = np.asarray(probability, dtype=np.float64)
    mass = float(p.sum())
    best = int(np.argmax(p)) if mass > 0 else -1
    mean_lon = mean_lat = None
    if mass > 0:
        mx, my = float(p @ grid.x) / mass, float(p @ grid.y) / mass
        lo, la = grid.projection.inverse(mx, my)
        mean_lon, mean_lat = float(lo), float(la)
    regions = tuple(region_of(grid, p, outside, lv) for lv in levels)
    if polygons:
        regions = tuple(with_polygon(grid, r) for r in regions)
    at = None
    if metastable is not None and mass > 0:
        if metastable.label.size != grid.n:
            raise ValueError(f"metastable regions cover {metastable.label.size} cells, the model {grid.n}")
        at = region_at(metastable, cell=best, posterior=p)
    return Prediction(
        time=np.datetime64(time, "s"),
        probability=p,
        outside=float(outside),
        most_likely_cell=best,
        most_likely_lon=float(grid.lon[best]) if best >= 0 else None,
        most_likely_lat=float(grid.lat[best]) if best >= 0 else None,
        most_likely_probability=float(p[best]) if best >= 0 else 0.0,
        mean_lon=mean_lon,
        mean_lat=mean_lat,
        regions=regions,
        metastable=at,
    )


@dataclass(frozen=True, eq=False)
class Forecast:
    """A prediction from one start at several times.

    Attributes:
        start: label, time and fix of the start (JSON-ready).
        predictions: one :class:`Prediction` per requested time, in the order asked.
        warnings: what the caller should know (held matrices past the model's time, a start
            moved to water).
        validity: the steps against the time the model covers (JSON-ready,
            :meth:`driftloc.timeline.Validity.to_dict`).
        members: how many chains were averaged.
        model: the model's name, id and checksum when known.
    """

    start: dict[str, Any]
    predictions: tuple[Prediction, ...]
    warnings: tuple[str, ...] = ()
    validity: dict[str, Any] | None = None
    members: int = 1
    model: dict[str, Any] = field(default_factory=dict)

    def to_dict(self, cells: bool = True, polygons: bool = False, probabilities: bool = False) -> dict[str, Any]:
        """JSON-ready form: the start, one summary per time (:meth:`Prediction.to_dict`),
        warnings, validity."""
        return {
            "start": self.start,
            "model": self.model,
            "members": self.members,
            "predictions": [
                p.to_dict(cells=cells, polygons=polygons, probabilities=probabilities) for p in self.predictions
            ],
            "warnings": list(self.warnings),
            "validity": self.validity,
        }

    def to_geojson(self) -> dict[str, Any]:
        """RFC 7946 FeatureCollection: per time a Point at the most likely cell, a Point at the
        mean, and a MultiPolygon per region, each with ``time``, ``kind`` and the summaries."""
        features: list[dict[str, Any]] = []
        for p in self.predictions:
            t = iso(p.time)
            base = {"time": t, "outside_probability": p.outside}
            if p.most_likely_cell >= 0:
                point = {"type": "Point", "coordinates": [p.most_likely_lon, p.most_likely_lat]}
                features.append(
                    _feature(
                        point,
                        {
                            **base,
                            "kind": "most_likely",
                            "cell": p.most_likely_cell,
                            "probability": p.most_likely_probability,
                        },
                    )
                )
            if p.mean_lon is not None:
                features.append(
                    _feature({"type": "Point", "coordinates": [p.mean_lon, p.mean_lat]}, {**base, "kind": "mean"})
                )
            for r in p.regions:
                if r.polygon is None:
                    continue
                features.append(
                    _feature(
                        r.polygon,
                        {
                            **base,
                            "kind": "region",
                            "level": r.level,
                            "area_km2": r.area_km2,
                            "n_cells": int((r.cells >= 0).sum()),
                            "includes_outside": r.includes_outside,
                        },
                    )
                )
        return {
            "type": "FeatureCollection",
            "features": features,
            "properties": {k: v for k, v in self.to_dict(cells=False).items() if k != "predictions"},
        }


def _feature(geometry: dict[str, Any], properties: dict[str, Any]) -> dict[str, Any]:
    return {"type": "Feature", "geometry": geometry, "properties": properties}
