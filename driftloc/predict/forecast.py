"""Predict a drifter's position from a start: :func:`predict` (chains and weights) and
:func:`predict_model` (a saved model), and the start from a localized track's GeoJSON
(:func:`track_start`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from driftloc.analysis import Metastable
from driftloc.cellmap import Chain
from driftloc.errors import LogError
from driftloc.model import Model
from driftloc.predict.forward import Start, posterior_start, propagate
from driftloc.predict.summary import LEVELS, Forecast, summarise
from driftloc.timeline import ValidityPolicy, iso


def predict(
    chains: Chain | Sequence[Chain],
    start: Start,
    times: Sequence[Any],
    *,
    weights: ArrayLike | None = None,
    metastable: Metastable | None = None,
    validity: ValidityPolicy | str = "hold",
    polygons: bool = True,
    levels: tuple[float, ...] = LEVELS,
    model: dict[str, Any] | None = None,
) -> Forecast:
    """Where the drifter is at each of ``times``, from ``start``.

    Args:
        chains: the model's chain, or its members (same grid and step).
        start: :func:`~driftloc.predict.fix_start`, :func:`~driftloc.predict.posterior_start`
            or :func:`track_start`.
        times: times at or after ``start.time`` (ISO strings, datetimes, datetime64; UTC).
        weights: the members' weights (default equal).
        metastable: the model's metastable regions, for the region the mass is in.
        validity: ``"hold"`` the last matrix past the model's time (and warn) or ``"refuse"``.
        polygons: outline the regions (GeoJSON MultiPolygons).
        levels: the regions' probabilities.
        model: name, id and checksum of the model, copied into the output.

    Returns:
        a :class:`~driftloc.predict.Forecast`, one :class:`~driftloc.predict.Prediction` per
        time in the order given.

    Raises:
        PredictionTimeError: a time before the start, or past the model's time under
            ``validity="refuse"``.
    """
    members = [chains] if isinstance(chains, Chain) else list(chains)
    run = propagate(members, start, times, weights=weights, validity=validity)
    grid = members[0].grid
    preds = tuple(
        summarise(grid, t, run.probability[i], float(run.outside[i]), metastable, polygons=polygons, levels=levels)
        for i, t in enumerate(run.times)
    )
    warnings = list(start.warnings)
    if run.validity.warning is not None:
        warnings.append(run.validity.warning)
    head: dict[str, Any] = {"kind": start.label, "time": iso(start.time)}
    if start.lon is not None:
        head.update(lon=start.lon, lat=start.lat)
    if start.outside:
        head["outside_probability"] = float(start.outside)
    return Forecast(
        start=head,
        predictions=preds,
        warnings=tuple(warnings),
        validity=run.validity.to_dict(),
        members=len(members),
        model=dict(model or {}),
    )


def model_members(model: Model) -> tuple[list[Chain], list[float]]:
    """The chains a prediction averages over and their weights: a model's forecast-error
    members (``model.members``: ``chains`` and their ``prior``) when it has them, else its one
    chain with weight 1."""
    members = getattr(model, "members", None)
    if members is None:
        return [model.chain], [1.0]
    return list(members.chains), [float(w) for w in members.prior]


def model_info(model: Model) -> dict[str, Any]:
    """Name, id and checksum of a model, for the output."""
    return {"name": model.meta.name, "model_id": model.meta.model_id, "checksum": model.checksum}


def predict_model(model: Model, start: Start, times: Sequence[Any], **options: Any) -> Forecast:
    """:func:`predict` with a model's members, metastable regions and identity."""
    chains, weights = model_members(model)
    return predict(
        chains, start, times, weights=weights, metastable=model.metastable, model=model_info(model), **options
    )


def track_start(feature: dict[str, Any], n_cells: int) -> Start:
    """The start of a prediction from a localized track's GeoJSON Feature (``driftloc
    localize``): its last time, with the probability uniform over the cells of the last
    credible region (``credible_region_cells``; the GeoJSON keeps the region, not the full
    posterior) plus the track's outside probability; a track written without regions starts
    from its last cell.

    Raises:
        LogError: not a track Feature, or its cells do not fit a model of ``n_cells`` cells.
    """
    props = feature.get("properties") if isinstance(feature, dict) else None
    if not isinstance(props, dict) or "datetimes" not in props or "cells" not in props:
        raise LogError("not a localized track: a GeoJSON Feature with 'datetimes' and 'cells' properties is needed")
    times = props["datetimes"]
    cells = props["cells"]
    if not times or not cells:
        raise LogError("the track has no points")
    label = f"track {props.get('log_id', '')}".strip()
    regions = props.get("credible_region_cells")
    last = np.asarray(regions[-1] if regions else [cells[-1]], dtype=np.int64)
    inside = last[last >= 0]
    if inside.size and (inside.max() >= n_cells):
        raise LogError(f"the track's cells do not fit the model's {n_cells} cells: localized with another model?")
    p = np.zeros(n_cells, dtype=np.float64)
    outside = float(props.get("outside_probability", 0.0) or 0.0)
    if inside.size:
        p[inside] = (1.0 - outside) / inside.size
    elif outside <= 0:
        raise LogError("the track's last region holds no water cell and no outside probability")

    coords = (feature.get("geometry") or {}).get("coordinates") or []
    start = posterior_start(p, times[-1], outside=outside, label=label)
    if coords:
        return Start(start.time, start.probability, start.outside, label, float(coords[-1][0]), float(coords[-1][1]))
    return start
