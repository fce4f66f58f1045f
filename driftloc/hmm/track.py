"""A localized track (:class:`Track`): the Viterbi path of a log with its posterior summaries, the
optional parts grouped (:class:`Credible`, :class:`Regions`, :class:`Outside`,
:class:`EndFix`), and its GeoJSON Feature (:meth:`Track.to_geojson`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from driftloc.analysis import RegionAt
from driftloc.declination import Declination
from driftloc.timeline import Validity, iso


@dataclass(frozen=True, eq=False)
class Credible:
    """The credible regions along a track of T + 1 points.

    Attributes:
        level: probability of the regions (0.9 by default).
        area_km2: ``(T + 1,)`` float64 area of the smallest region holding ``level`` of the
            posterior mass at each point.
        n_cells: ``(T + 1,)`` int64 number of cells in that region (-1: not known).
        cells: the regions themselves, T + 1 int64 arrays of cell ids (by decreasing
            posterior; -1 stands for the outside state of an open chain), when they were asked
            for and the dense marginals fit; else ``None``.
    """

    level: float
    area_km2: NDArray[np.float64]
    n_cells: NDArray[np.int64]
    cells: tuple[NDArray[np.int64], ...] | None = None


@dataclass(frozen=True, eq=False)
class Regions:
    """The long-term flow regions of a track (from the model's :class:`~driftloc.analysis.Groups`).

    Attributes:
        final: region label of the last point (``B_i``, ``B(j)``, ``B(i,j)`` or ``"outside"``).
        attractors: labels ``B_1..B_g`` matching ``absorption``.
        absorption: ``(g,)`` float64 probability that the drifter ends in each attractor (the
            final posterior marginal times ``groups.absorption``), ``None`` when the analysis
            has no absorption matrix. With open edges it sums to the probability of staying in
            the domain.
        labels: per-point region labels, ``None`` when not known (a stored track keeps only
            the last point's).
    """

    final: str
    attractors: tuple[str, ...]
    absorption: NDArray[np.float64] | None = None
    labels: tuple[str, ...] | None = None


@dataclass(frozen=True, eq=False)
class Outside:
    """Where a track left the domain through an open edge.

    Attributes:
        mask: ``(T + 1,)`` bool: the Viterbi path is outside at this point (its cell is then -1,
            its position where it crossed the edge, one cell beyond it, and its posterior the
            probability of having left there by then).
        left_at: time of the first point outside, ``None`` if the path stays inside.
        probability: posterior probability of being outside at the last point.
    """

    mask: NDArray[np.bool_]
    left_at: np.datetime64 | None = None
    probability: float = 0.0


@dataclass(frozen=True)
class EndFix:
    """How the track met the log's end (surfacing) fix (:mod:`driftloc.hmm.surfacing`).

    Attributes:
        p_value: the fix's p-value under the model given the readings
            (:func:`driftloc.hmm.posterior.end_p_value`), ``None`` when not computed.
        reachable: some path reaches the fix; ``False``: the decoders ran with the reachable
            cells nearest to it instead (and the track warns).
    """

    p_value: float | None
    reachable: bool = True


@dataclass(frozen=True, eq=False)
class MemberWeights:
    """The posterior over a model's forecast-error members (:mod:`driftloc.members`).

    Attributes:
        weights: ``(K,)`` float64 posterior probability of each member given the log (for a
            switching member: of the member at the last point).
        labels: a name per member.
        best: the most probable member, whose Viterbi path the track is.
        switch: probability per step that the member was drawn afresh (``None``: persistent).
    """

    weights: NDArray[np.float64]
    labels: tuple[str, ...]
    best: int
    switch: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "weights": [float(w) for w in self.weights],
            "labels": list(self.labels),
            "best": int(self.best),
            "switch": self.switch,
        }


@dataclass(frozen=True, eq=False)
class Track:
    """A localized drifter track of T + 1 points: the Viterbi path and its summaries.

    Attributes:
        log_id: the log's identifier.
        times: ``(T + 1,)`` datetime64[s] UTC.
        cells: ``(T + 1,)`` int64 Viterbi cells (-1: outside the domain).
        lon, lat: ``(T + 1,)`` float64 degrees of the cell centres; with the end mode ``"fix"``
            the last point is the end fix itself.
        posterior: ``(T + 1,)`` float64 posterior marginal of the Viterbi cell at each point.
        log_probability: joint log-probability of the Viterbi path (with the end-fix term).
        log_likelihood: log-likelihood of the readings summed over all paths.
        credible: the credible regions along the track.
        warnings: what the caller should know about the fixes and the log's time (an end fix
            unreachable or very unlikely, a start moved to water, a log outside the model's
            time); empty when all is well.
        regions: the flow regions, when the model's analysis was given.
        metastable: the metastable region of the last point, each region's probability under
            the final posterior marginal and the 7-day exit probability
            (:func:`driftloc.analysis.region_at`), when the model's metastable regions were
            given and the drifter is inside.
        outside: where the path left the domain (never, on a closed chain); ``None`` when not
            known (a stored track).
        end_fix: how the track met the end fix, when the log has one and it was used.
        declination: the magnetic declination applied to the readings (at the start fix and
            the log's start time), ``None`` for a log in true north.
        validity: where the log lies against the time the model covers (its warning is also
            one of ``warnings``).
        members: the posterior over the model's forecast-error members, when the track was
            localized over them (:func:`driftloc.members.localize_members`: the path is the best
            member's, the posterior summaries the mixture's).
    """

    log_id: str
    times: NDArray[np.datetime64]
    cells: NDArray[np.int64]
    lon: NDArray[np.float64]
    lat: NDArray[np.float64]
    posterior: NDArray[np.float64]
    log_probability: float
    log_likelihood: float
    credible: Credible
    warnings: tuple[str, ...] = ()
    regions: Regions | None = None
    metastable: RegionAt | None = None
    outside: Outside | None = None
    end_fix: EndFix | None = None
    declination: Declination | None = None
    validity: Validity | None = None
    members: MemberWeights | None = None

    @property
    def n_points(self) -> int:
        return int(self.cells.size)

    def to_geojson(self) -> dict[str, Any]:
        """RFC 7946 Feature: LineString of ``[lon, lat]`` with per-point properties (arrays
        aligned with the coordinates, times as ISO 8601 UTC strings in ``datetimes`` as in OGC
        Moving Features)."""
        coords = [[float(a), float(b)] for a, b in zip(self.lon, self.lat, strict=True)]
        credible, regions, outside, declination = self.credible, self.regions, self.outside, self.declination
        props: dict[str, Any] = {
            "log_id": self.log_id,
            "datetimes": [_iso(t) for t in self.times],
            "cells": [int(c) for c in self.cells],
            "posterior": [float(p) for p in self.posterior],
            "credible_level": float(credible.level),
            "credible_area_km2": [float(a) for a in credible.area_km2],
            "credible_cells": [int(c) for c in credible.n_cells],
            "log_probability": float(self.log_probability),
            "log_likelihood": float(self.log_likelihood),
            "regions": None if regions is None or regions.labels is None else list(regions.labels),
            "final_region": None if regions is None else regions.final,
            "absorption": None
            if regions is None or regions.absorption is None
            else [float(a) for a in regions.absorption],
            "attractors": None if regions is None else list(regions.attractors),
            "warnings": list(self.warnings),
            "declination_deg": None if declination is None else declination.deg,
            "wmm_model": None if declination is None else declination.model,
            "end_p_value": None if self.end_fix is None else self.end_fix.p_value,
            "outside": [False] * self.n_points if outside is None else [bool(o) for o in outside.mask],
            "left_domain_at": None if outside is None or outside.left_at is None else _iso(outside.left_at),
            "outside_probability": 0.0 if outside is None else float(outside.probability),
            "validity": None if self.validity is None else self.validity.to_dict(),
        }
        if credible.cells is not None:
            props["credible_region_cells"] = [[int(c) for c in r] for r in credible.cells]
        if self.members is not None:
            props["members"] = self.members.to_dict()
        return {"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords}, "properties": props}


def _iso(t: np.datetime64) -> str:
    return iso(t) or ""
