"""How good is a forward prediction: simulated drifters from a surfacing fix, their true positions
after 1, 3, 5 and 10 days (or the data's length) against what each method predicted.

Methods (what a user would run instead, and driftloc's own):

``driftloc``
    :func:`driftloc.predict.predict` from the fix over the model's chain: most likely cell, mean,
    90 % region (water cells plus the outside state).
``advection``
    One deterministic RK4 trajectory from the fix through the model's field, no diffusion (what
    OpenDrift or Parcels give without a random walk): a point, no region.
``particles``
    A cloud of ``particles`` RK4 trajectories with the calibrated random-walk diffusivity (the
    particle filter's: ``pf_diffusivity`` or the chain's own spread,
    :func:`~driftloc.evaluation.methods.particle_filter.filter_diffusivity`): its densest cell,
    its mean, and the smallest set of cells (plus outside) holding 90 % of the particles.

The truth is a setting's ocean (:mod:`driftloc.evaluation.truth`): the model's field plus a
random perturbation (forecast error), another record or a later day of a series. A drifter whose
truth leaves the domain before the last horizon is drawn again (the ocean has no position for it
after the edge), so every truth stays inside: the regions scored are those of the predicted
distribution given that the drifter is still inside (the water cells only, renormalised; the
cloud's particles still inside), the question the kept truths answer. The outside state is not
scored. Distances are km on the model's plane; areas km^2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from datetime import timedelta
from functools import partial

import numpy as np
from numpy.typing import NDArray

from driftloc.cellmap import Chain
from driftloc.errors import LeftDomainError
from driftloc.evaluation.methods.base import snap_inside
from driftloc.evaluation.methods.particle_filter import filter_diffusivity
from driftloc.evaluation.truth.base import Ocean, TruthContext
from driftloc.flow import GridField, advect
from driftloc.predict import fix_start, predict, region_of

#: horizons of the prediction section, days
HORIZONS_DAYS: tuple[float, ...] = (1.0, 3.0, 5.0, 10.0)
PREDICTION_METHODS: tuple[str, ...] = ("driftloc", "advection", "particles")
#: the credible level scored (its coverage target is 85-95 %)
LEVEL = 0.9
#: draws of a start before a setting is given up (its drifters keep leaving the domain)
MAX_DRAWS = 50


@dataclass(frozen=True)
class PredictionRow:
    """One drifter, one method, one horizon.

    Attributes:
        distance_ml_km: truth to the most likely cell's centre (advection: its one position).
        distance_mean_km: truth to the mean position (advection: the same position).
        covered: the truth's cell is in the 90 % region (``None``: the method has no region).
        area_km2: area of the 90 % region (``None``: no region).
    """

    setting: str
    drifter: int
    method: str
    horizon_days: float
    distance_ml_km: float
    distance_mean_km: float
    covered: bool | None
    area_km2: float | None


def horizon_steps(horizons_days: Sequence[float], dt: float) -> NDArray[np.int64]:
    """``(H,)`` int64 model steps of each horizon (rounded, at least 1)."""
    return np.maximum(np.rint(np.asarray(horizons_days, dtype=np.float64) * 86400.0 / dt), 1).astype(np.int64)


def _drift(ocean: Ocean, chain: Chain, steps: int, rng: np.random.Generator):  # noqa: ANN202 - TrueTrack
    for _ in range(MAX_DRAWS):
        try:
            return ocean.drift(int(rng.integers(chain.n)), steps, rng)
        except LeftDomainError:
            continue
    raise ValueError(f"{MAX_DRAWS} simulated drifters in a row left the domain within {steps} steps")


def _km(tx: float, ty: float, x: float, y: float) -> float:
    """Distance in km from the truth ``(tx, ty)`` to ``(x, y)`` (metres on the model's plane)."""
    return float(np.hypot(x - tx, y - ty)) / 1000.0


def _cloud_distribution(
    field: GridField, e: NDArray[np.float64], x: NDArray[np.float64], n: int
) -> tuple[NDArray[np.float64], float]:
    """The particles as a distribution over the ``n`` cells and the share that left (cell -1)."""
    cells = field.cells(e, x)
    inside = cells >= 0
    p = np.bincount(cells[inside], minlength=n).astype(np.float64) / cells.size
    return p, float(1.0 - inside.mean())


def evaluate_predictions(
    ctx: TruthContext,
    oceans: dict[str, Ocean],
    *,
    drifters: int = 20,
    horizons_days: Sequence[float] = HORIZONS_DAYS,
    particles: int = 500,
    seed: int = 0,
) -> list[PredictionRow]:
    """Score the three methods on ``drifters`` simulated drifters per setting (``oceans``: name ->
    its ocean, made from ``ctx``) at each horizon; seeded by ``seed`` and the setting's order."""
    chain = ctx.chain
    grid = chain.grid
    cfg = ctx.config
    field = ctx.model_field
    steps = horizon_steps(horizons_days, chain.dt)
    k_diff = filter_diffusivity(chain, cfg)
    rows: list[PredictionRow] = []
    for s_index, (name, ocean) in enumerate(oceans.items()):
        for d in range(drifters):
            rng = np.random.default_rng([seed, s_index, d])
            truth = _drift(ocean, chain, int(steps.max()), rng)
            start = fix_start(chain, float(truth.lat[0]), float(truth.lon[0]), truth.start_time)
            times = [truth.start_time + timedelta(seconds=float(k) * chain.dt) for k in steps]
            forecast = predict(chain, start, times, polygons=False, levels=())
            e0, x0 = snap_inside(field, *field.from_lonlat(float(truth.lon[0]), float(truth.lat[0])))
            common = {"steps": int(steps.max()), "dt": chain.dt, "substep_s": cfg.substep_s,
                      "start_record": truth.start_record, "boundary": cfg.boundary,
                      "open_edges": chain.edges == "open"}  # fmt: skip
            ae, ax = advect(field, e0[:1], x0[:1], **common)
            pe, px = advect(
                field, np.repeat(e0[:1], particles), np.repeat(x0[:1], particles), diffusivity=k_diff, rng=rng, **common
            )
            for h, (days, k) in enumerate(zip(horizons_days, steps, strict=True)):
                tcell = int(truth.cells[k])
                dist = partial(_km, float(truth.x[k]), float(truth.y[k]))
                pred = forecast.predictions[h]
                region = region_of(grid, pred.probability, 0.0, LEVEL)  # given inside
                mass = float(pred.probability.sum())
                mx, my = (
                    (float(pred.probability @ grid.x) / mass, float(pred.probability @ grid.y) / mass)
                    if mass
                    else (np.nan, np.nan)
                )
                best = pred.most_likely_cell
                rows.append(PredictionRow(
                    name, d, "driftloc", float(days),
                    dist(float(grid.x[best]), float(grid.y[best])) if best >= 0 else np.nan, dist(mx, my),
                    region.contains(tcell), region.area_km2,
                ))  # fmt: skip
                a = dist(*(float(v[0]) for v in field.to_metres(ae[k], ax[k]))) if np.isfinite(ae[k, 0]) else np.nan
                rows.append(PredictionRow(name, d, "advection", float(days), a, a, None, None))
                p, _ = _cloud_distribution(field, pe[k], px[k], grid.n)
                cloud = region_of(grid, p, 0.0, LEVEL)  # the particles still inside
                ok = np.isfinite(pe[k])  # NaN: the particle left the domain
                cx, cy = field.to_metres(pe[k][ok], px[k][ok])
                top = int(np.argmax(p)) if p.any() else -1
                rows.append(PredictionRow(
                    name, d, "particles", float(days),
                    dist(float(grid.x[top]), float(grid.y[top])) if top >= 0 else np.nan,
                    dist(float(cx.mean()), float(cy.mean())) if ok.any() else np.nan,
                    cloud.contains(tcell), cloud.area_km2,
                ))  # fmt: skip
    return rows


@dataclass(frozen=True)
class PredictionSummary:
    """One setting, method and horizon over its drifters: medians of the distances and the
    area, and the share of truths inside the 90 % region (``None`` without regions)."""

    setting: str
    method: str
    horizon_days: float
    n: int
    median_ml_km: float
    median_mean_km: float
    coverage: float | None
    median_area_km2: float | None


def summarise_predictions(rows: Sequence[PredictionRow]) -> list[PredictionSummary]:
    """The rows grouped by setting, method and horizon (in the order they first appear)."""
    groups: dict[tuple[str, str, float], list[PredictionRow]] = {}
    for r in rows:
        groups.setdefault((r.setting, r.method, r.horizon_days), []).append(r)
    out = []
    for (setting, method, days), rs in groups.items():
        cov = [r.covered for r in rs if r.covered is not None]
        areas = [r.area_km2 for r in rs if r.area_km2 is not None]
        out.append(PredictionSummary(
            setting, method, days, len(rs),
            float(np.nanmedian([r.distance_ml_km for r in rs])),
            float(np.nanmedian([r.distance_mean_km for r in rs])),
            float(np.mean(cov)) if cov else None,
            float(np.median(areas)) if areas else None,
        ))  # fmt: skip
    return out


def prediction_table(summary: Sequence[PredictionSummary]) -> str:
    """The summary as a Markdown table (one row per setting, horizon and method)."""
    lines = [
        "| setting | horizon | method | drifters | median km to most likely | median km to mean | 90 % coverage | median 90 % area km² |",
        "|---|---:|---|---:|---:|---:|---:|---:|",
    ]
    order = sorted(summary, key=lambda s: (s.setting, s.horizon_days, PREDICTION_METHODS.index(s.method)))
    for s in order:
        cov = "—" if s.coverage is None else f"{100 * s.coverage:.0f} %"
        area = "—" if s.median_area_km2 is None else f"{s.median_area_km2:.0f}"
        lines.append(
            f"| {s.setting} | {s.horizon_days:g} d | {s.method} | {s.n} | {s.median_ml_km:.1f} | "
            f"{s.median_mean_km:.1f} | {cov} | {area} |"
        )
    return "\n".join(lines)


def summary_records(summary: Sequence[PredictionSummary]) -> list[dict[str, object]]:
    """JSON-ready form of the summary."""
    return [asdict(s) for s in summary]


def prediction_context(chain: Chain, cfg: object, truth_layer: object = None) -> TruthContext:
    """The :class:`TruthContext` of ``chain`` (as the evaluation's runner makes it)."""
    from driftloc.simulate import record_time

    return TruthContext(
        chain, GridField.from_chain(chain), truth_layer, cfg, record_time(chain.times, cfg.start_record)
    )


def run_prediction_evaluation(
    chain: Chain,
    settings: Sequence[str],
    cfg: object,
    *,
    truth_layer: object = None,
    drifters: int = 20,
    horizons_days: Sequence[float] = HORIZONS_DAYS,
    particles: int = 500,
) -> list[PredictionSummary]:
    """:func:`evaluate_predictions` for the named truth settings
    (:data:`~driftloc.evaluation.truth.SETTINGS`), seeded by ``cfg.seed``, summarised."""
    from driftloc.evaluation.truth import SETTINGS

    longest = int(horizon_steps(horizons_days, chain.dt).max())
    # the truths drift for the longest horizon (a series' truth checks its records cover it)
    cfg = replace(cfg, steps=(longest,), experiments=("length",))
    ctx = prediction_context(chain, cfg, truth_layer)
    known = SETTINGS
    unknown = [s for s in settings if s not in known]
    if unknown:
        raise ValueError(f"unknown truth setting(s) {unknown}; known: {sorted(known)}")
    oceans = {name: known[name].ocean(ctx) for name in settings}
    rows = evaluate_predictions(
        ctx, oceans, drifters=drifters, horizons_days=horizons_days, particles=particles, seed=cfg.seed
    )
    return summarise_predictions(rows)


#: the page's settings on the sample's frozen model (the other record is the sample's record 3)
PAGE_SETTINGS: tuple[str, ...] = ("rk4", "rk4-perturbed", "rk4-layer")
#: the page's setting on the tidal series' time-varying model (the forecast clock)
SERIES_SETTINGS: tuple[str, ...] = ("rk4-forecast",)


def page_tables(
    sample: tuple[Chain, object],
    series: tuple[Chain, object, float] | None,
    cfg: object,
    *,
    drifters: int,
    particles: int,
) -> dict[str, str]:
    """The page's two prediction tables: ``prediction`` (the sample's model, ``chain`` with its
    truth layer, :data:`PAGE_SETTINGS`, :data:`HORIZONS_DAYS`) and ``prediction-series`` (the
    series' time-varying model with its layer and length in days, :data:`SERIES_SETTINGS`, the
    horizons of :data:`HORIZONS_DAYS` that fit the series, then its last whole day)."""
    chain, layer = sample
    out = {
        "prediction": prediction_table(
            run_prediction_evaluation(chain, PAGE_SETTINGS, cfg, truth_layer=layer, drifters=drifters, particles=particles)
        )
    }
    if series is not None:
        s_chain, s_layer, days = series
        last = float(np.floor(days - 1.0))  # a drift starts at the model's first step and must end in the records
        horizons = tuple(h for h in HORIZONS_DAYS if h < last) + (last,)
        out["prediction-series"] = prediction_table(
            run_prediction_evaluation(
                s_chain, SERIES_SETTINGS, cfg, truth_layer=s_layer, drifters=drifters, horizons_days=horizons,
                particles=particles,
            )
        )  # fmt: skip
    return out
