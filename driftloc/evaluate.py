"""Evaluation: the paper's three experiments, with baselines, in two kinds of setting.

Experiments (as in the paper's Simulation Results):

``length``
    Error vs log length: ``runs`` drifters per length in ``steps`` (20, 40, 60, 80, 100), start
    cells uniform over the water.
``region``
    Error by start region: every attractor ``B_i`` and transient group ``B(j)``, ``B(i,j)``, ...
    with at least ``min_region_cells`` cells, ``region_runs`` (20) drifters of ``region_steps``
    (40) steps each, start cells uniform in the region.
``start``
    Deterministic vs neighbourhood start distribution: ``start_runs`` (50) drifters of
    ``start_steps`` (50) steps; the HMM with all mass on the start cell vs uniform over its
    ``ring``-neighbourhood (the paper's "probabilistic" start).

Settings (how the truth is made; see :mod:`driftloc.simulate`):

``chain``
    Sampled from the model's own chain (the paper's setting): the truth is the HMM's generative
    model.
``rk4``
    RK4 in the model's own field plus diffusion ``K`` (same field, different dynamics: sub-cell
    start, continuous motion, random walk).
``rk4-perturbed``
    RK4 in the model's field plus a smooth divergence-free random perturbation of RMS
    ``perturbation`` m/s and length scale ``perturbation_km`` (a fresh one per run), plus
    diffusion: forecast error.
``rk4-layer``
    RK4 in another ROMS field on the model's grid (``truth_layer``, record ``truth_record``),
    e.g. another record of the model's series: forecast error from real data.

Methods estimated in every run (the HMM ones are Viterbi paths, :func:`driftloc.hmm.viterbi`,
the track :func:`driftloc.hmm.localize` returns):
``hmm`` (Viterbi, deterministic start, end fix ignored), ``hmm_neighbourhood`` (start uniform
over the ring), ``hmm_uniform`` (start uniform over all water), ``hmm_end`` (deterministic start
plus the soft end fix), and the baselines of :mod:`driftloc.baselines`: ``dead_reckoning``,
``particle_filter`` and ``straight_line`` (uses the end fix).

Metrics, all in km from great-circle distances (:func:`driftloc.geo.haversine_m`) between the
estimated and the true position at each of the T + 1 log times: ``final_km`` (last point),
``summed_km`` (sum over the T points after each reading: the paper's whole-trajectory error) and
``mean_km`` (``summed_km / T``).

Every run draws its random numbers from ``numpy.random.default_rng([seed, setting, experiment,
config, run])`` (stable integer codes), so a report is reproducible run by run, whatever else
is evaluated alongside: the same seed gives an identical CSV.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
import time
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from driftloc.analysis import Groups
from driftloc.baselines import (
    Estimate,
    chain_diffusivity,
    dead_reckoning,
    particle_filter,
    straight_line,
)
from driftloc.cellmap import Chain
from driftloc.cells import CellGrid
from driftloc.flow import GridField
from driftloc.geo import haversine_m
from driftloc.hmm import (
    CompassHMM,
    Emission,
    check_interval,
    end_log_weights,
    start_distribution,
    viterbi,
)
from driftloc.layer import Layer
from driftloc.model import Model
from driftloc.simulate import SimulatedDrifter, simulate_chain, simulate_rk4

SETTINGS: dict[str, str] = {
    "chain": "truth sampled from the model's own chain (the paper's setting)",
    "rk4": "truth: RK4 + diffusion in the model's own field (same field)",
    "rk4-perturbed": "truth: RK4 + diffusion in the model's field plus a smooth random perturbation (forecast error)",
    "rk4-layer": "truth: RK4 + diffusion in another ROMS field on the model grid (forecast error)",
}
#: stable integer codes used in the per-run seeds (never reuse or renumber)
_SETTING_CODE = {"chain": 1, "rk4": 2, "rk4-perturbed": 3, "rk4-layer": 4}
EXPERIMENTS: tuple[str, ...] = ("length", "region", "start")
_EXPERIMENT_CODE = {"length": 1, "region": 2, "start": 3}
METHODS: tuple[str, ...] = (
    "hmm",
    "hmm_neighbourhood",
    "hmm_uniform",
    "hmm_end",
    "dead_reckoning",
    "particle_filter",
    "straight_line",
)
#: methods that do not use the end fix (fair competitors of the HMM's final-location estimate)
NO_END_METHODS: tuple[str, ...] = ("hmm", "hmm_uniform", "dead_reckoning", "particle_filter")
METRICS: tuple[str, ...] = ("final_km", "summed_km", "mean_km")
CSV_FIELDS: tuple[str, ...] = (
    "setting",
    "experiment",
    "config",
    "run",
    "steps",
    "start_cell",
    "start_region",
    "end_region",
    "end_cell",
    "travel_km",
    "off_support",
    "method",
    "final_km",
    "summed_km",
    "mean_km",
)
_LABELS = {
    "hmm": "HMM",
    "hmm_neighbourhood": "HMM, neighbourhood start",
    "hmm_uniform": "HMM, uniform start",
    "hmm_end": "HMM + end fix",
    "dead_reckoning": "dead reckoning",
    "particle_filter": "particle filter",
    "straight_line": "straight line (fixes)",
}


# ----------------------------------------------------------------------------------------------
# Metrics
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackErrors:
    """Errors of one estimated track against the truth, in km."""

    final_km: float
    summed_km: float
    mean_km: float


def track_errors(true_lon: ArrayLike, true_lat: ArrayLike, est_lon: ArrayLike, est_lat: ArrayLike) -> TrackErrors:
    """Final-location, summed and mean per-step error in km of an estimate against the truth.

    All four arguments are ``(T + 1,)`` degrees (T >= 1). ``summed_km`` sums the great-circle
    distances at the T points after each reading (the paper's whole-trajectory error);
    ``mean_km = summed_km / T``.
    """
    tl = np.asarray(true_lon, dtype=np.float64)
    ta = np.asarray(true_lat, dtype=np.float64)
    el = np.asarray(est_lon, dtype=np.float64)
    ea = np.asarray(est_lat, dtype=np.float64)
    if not (tl.shape == ta.shape == el.shape == ea.shape) or tl.ndim != 1 or tl.size < 2:
        raise ValueError(
            "true and estimated tracks must be equal 1-D arrays of T + 1 >= 2 points, got "
            f"{tl.shape}, {ta.shape}, {el.shape}, {ea.shape}"
        )
    d_km = haversine_m(el, ea, tl, ta) / 1000.0
    summed = float(d_km[1:].sum())
    return TrackErrors(final_km=float(d_km[-1]), summed_km=summed, mean_km=summed / (tl.size - 1))


# ----------------------------------------------------------------------------------------------
# Configuration and results
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvaluationConfig:
    """Everything that determines an evaluation (units in the names or the docs).

    Attributes:
        runs: drifters per log length (experiment ``length``).
        steps: log lengths (number of compass readings) of experiment ``length``.
        region_steps, region_runs: log length and drifters per region (experiment ``region``).
        start_steps, start_runs: log length and drifters (experiment ``start``).
        truth: settings to evaluate (keys of :data:`SETTINGS`).
        experiments: experiments to run (subset of :data:`EXPERIMENTS`).
        seed: base seed of every run's generator.
        diffusivity: truth diffusivity K in m^2/s (``rk4*`` settings).
        perturbation: RMS speed in m/s of the ``rk4-perturbed`` perturbation.
        perturbation_km: its length scale (Gaussian smoothing standard deviation) in km.
        truth_record: record of ``truth_layer`` used by ``rk4-layer``.
        substep_s: RK4 sub-step in seconds (truth, dead reckoning, particle filter).
        boundary: ``"stop"`` or ``"reflect"`` at walls.
        particles: particle-filter particles.
        pf_diffusivity: particle-filter diffusivity in m^2/s (``None``: the chain's own spread,
            :func:`driftloc.baselines.chain_diffusivity`).
        q: the HMM's (and particle filter's) compass accuracy, :class:`Emission` ``q``.
        compass_q: the simulated compass's accuracy (the truth's noise).
        ring: neighbourhood start: cells within ``ring`` grid steps of the start cell.
        end_sigma_km: soft end-fix sigma of ``hmm_end`` (``None``: one cell size).
        min_region_cells: smallest region evaluated in experiment ``region``.
        max_regions: at most this many regions (attractors first, then by size).
        start_record: chain / field record of the first interval.
        methods: methods to estimate (subset of :data:`METHODS`, must include ``"hmm"``).
    """

    runs: int = 50
    steps: tuple[int, ...] = (20, 40, 60, 80, 100)
    region_steps: int = 40
    region_runs: int = 20
    start_steps: int = 50
    start_runs: int = 50
    truth: tuple[str, ...] = ("chain", "rk4", "rk4-perturbed")
    experiments: tuple[str, ...] = EXPERIMENTS
    seed: int = 0
    diffusivity: float = 10.0
    perturbation: float = 0.1
    perturbation_km: float = 25.0
    truth_record: int = 0
    substep_s: float = 3600.0
    boundary: str = "stop"
    particles: int = 1000
    pf_diffusivity: float | None = None
    q: float = 0.8
    compass_q: float = 0.8
    ring: int = 1
    end_sigma_km: float | None = None
    min_region_cells: int = 3
    max_regions: int = 10
    start_record: int = 0
    methods: tuple[str, ...] = METHODS

    def __post_init__(self) -> None:
        for name in ("runs", "region_runs", "start_runs", "region_steps", "start_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.steps or min(self.steps) < 1:
            raise ValueError(f"steps must be positive log lengths, got {self.steps}")
        bad = [t for t in self.truth if t not in SETTINGS]
        if bad or not self.truth:
            raise ValueError(f"unknown truth setting(s) {bad}; choose from {list(SETTINGS)}")
        bad = [e for e in self.experiments if e not in EXPERIMENTS]
        if bad or not self.experiments:
            raise ValueError(f"unknown experiment(s) {bad}; choose from {list(EXPERIMENTS)}")
        if self.particles < 1:
            raise ValueError(f"particles must be >= 1, got {self.particles}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or "hmm" not in self.methods:
            raise ValueError(f"methods must be a subset of {list(METHODS)} including 'hmm', got {self.methods}")

    @classmethod
    def quick(cls, **overrides: Any) -> EvaluationConfig:
        """A small configuration for smoke tests and ``--quick`` (seconds, not minutes)."""
        base: dict[str, Any] = dict(
            runs=5,
            steps=(10, 20),
            region_steps=20,
            region_runs=3,
            start_steps=20,
            start_runs=5,
            particles=200,
        )
        base.update(overrides)
        return cls(**base)


@dataclass(frozen=True)
class RunRecord:
    """One method's errors on one simulated drifter (one CSV row).

    ``travel_km`` is the true start-to-end displacement; ``off_support`` the fraction of the
    truth's T cell moves that have zero probability in the model's chain (moves the HMM cannot
    make and must explain as compass errors).
    """

    setting: str
    experiment: str
    config: str
    run: int
    steps: int
    start_cell: int
    start_region: str
    end_region: str
    end_cell: int
    travel_km: float
    off_support: float
    method: str
    final_km: float
    summed_km: float
    mean_km: float


@dataclass(frozen=True, eq=False)
class ExampleTrack:
    """A drifter and every method's estimate, for the example map."""

    setting: str
    truth: SimulatedDrifter
    estimates: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]
    travel_km: float = 0.0


@dataclass(frozen=True, eq=False)
class EvaluationReport:
    """Result of :func:`run_evaluation`: every run's errors plus what produced them."""

    config: EvaluationConfig
    model_info: dict[str, Any]
    records: tuple[RunRecord, ...]
    regions: tuple[str, ...]
    skipped_regions: tuple[str, ...]
    examples: tuple[ExampleTrack, ...] = ()
    elapsed_s: float = 0.0
    grid: CellGrid | None = None
    attractor_cells: NDArray[np.int64] | None = None
    files: dict[str, Path] = field(default_factory=dict)

    # -- selection ----------------------------------------------------------------------------

    def select(
        self,
        *,
        setting: str | None = None,
        experiment: str | None = None,
        config: str | None = None,
        method: str | None = None,
    ) -> list[RunRecord]:
        """Records matching every given field, in run order."""
        return [
            r
            for r in self.records
            if (setting is None or r.setting == setting)
            and (experiment is None or r.experiment == experiment)
            and (config is None or r.config == config)
            and (method is None or r.method == method)
        ]

    def errors(
        self, setting: str, experiment: str, config: str | None, method: str, metric: str
    ) -> NDArray[np.float64]:
        """``(runs,)`` float64 values of ``metric`` (km) in run order."""
        if metric not in METRICS:
            raise ValueError(f"unknown metric {metric!r}; choose from {METRICS}")
        rows = self.select(setting=setting, experiment=experiment, config=config, method=method)
        return np.array([getattr(r, metric) for r in rows], dtype=np.float64)

    def configs(self, experiment: str) -> list[str]:
        """Configurations of an experiment in evaluation order (lengths, regions, ``"start"``)."""
        seen: dict[str, None] = {}
        for r in self.records:
            if r.experiment == experiment:
                seen.setdefault(r.config, None)
        return list(seen)

    def settings(self) -> list[str]:
        seen: dict[str, None] = {}
        for r in self.records:
            seen.setdefault(r.setting, None)
        return list(seen)

    def comparison(
        self,
        setting: str,
        baseline: str,
        *,
        experiment: str = "length",
        config: str | None = None,
        metric: str = "final_km",
        method: str = "hmm",
    ) -> Comparison:
        """Paired comparison of ``method`` with ``baseline`` over the same drifters."""
        a = self.errors(setting, experiment, config, method, metric)
        b = self.errors(setting, experiment, config, baseline, metric)
        return Comparison.of(a, b)

    def hmm_beats_dead_reckoning(self, setting: str, metric: str = "final_km") -> bool:
        """Whether the HMM's median error is below dead reckoning's at every log length."""
        cfgs = self.configs("length")
        if not cfgs or "dead_reckoning" not in self.config.methods:
            return False
        return all(
            self.comparison(setting, "dead_reckoning", config=c, metric=metric).median_a
            < self.comparison(setting, "dead_reckoning", config=c, metric=metric).median_b
            for c in cfgs
        )

    # -- output -------------------------------------------------------------------------------

    def to_csv(self) -> str:
        """All runs as CSV text (fixed 6-decimal floats: identical for identical seeds)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(CSV_FIELDS)
        for r in self.records:
            row = []
            for name in CSV_FIELDS:
                val = getattr(r, name)
                row.append(f"{val:.6f}" if isinstance(val, float) else str(val))
            w.writerow(row)
        return buf.getvalue()

    def summary_markdown(self, image_dir: str | None = None) -> str:
        """The markdown summary (tables; image links when ``image_dir`` is given)."""
        return _markdown(self, image_dir)

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        """Write ``runs.csv``, ``summary.md``, ``config.json`` and the PNG figures into
        ``out_dir`` (created); returns the paths by name."""
        import json

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        files: dict[str, Path] = {}
        (out / "runs.csv").write_text(self.to_csv())
        files["csv"] = out / "runs.csv"
        files.update(write_figures(self, out))
        (out / "summary.md").write_text(self.summary_markdown(image_dir="."))
        files["markdown"] = out / "summary.md"
        meta = {
            "config": asdict(self.config),
            "model": self.model_info,
            "elapsed_s": round(self.elapsed_s, 1),
            "regions": list(self.regions),
            "skipped_regions": list(self.skipped_regions),
        }
        (out / "config.json").write_text(json.dumps(meta, indent=2, default=str))
        files["config"] = out / "config.json"
        self.files.update(files)
        return files


@dataclass(frozen=True)
class Comparison:
    """Paired comparison of errors ``a`` (the HMM) and ``b`` (a baseline) on the same runs.

    Attributes:
        n: number of paired runs.
        median_a, median_b: medians in km.
        reduction: ``1 - median_a / median_b`` (positive: ``a`` better), NaN if ``median_b`` is 0.
        win_rate: fraction of runs with ``a < b`` (ties count half).
        median_difference: median of ``a - b`` over runs, km.
    """

    n: int
    median_a: float
    median_b: float
    reduction: float
    win_rate: float
    median_difference: float

    @classmethod
    def of(cls, a: NDArray[np.float64], b: NDArray[np.float64]) -> Comparison:
        if a.shape != b.shape:
            raise ValueError(f"paired comparison needs equal runs, got {a.shape} and {b.shape}")
        if a.size == 0:
            nan = float("nan")
            return cls(0, nan, nan, nan, nan, nan)
        ma, mb = float(np.median(a)), float(np.median(b))
        wins = float(np.mean(np.where(a < b, 1.0, np.where(a == b, 0.5, 0.0))))
        red = 1.0 - ma / mb if mb > 0 else float("nan")
        return cls(int(a.size), ma, mb, red, wins, float(np.median(a - b)))


# ----------------------------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------------------------


def _config_code(experiment: str, config: str) -> int:
    if experiment == "length":
        return int(config)
    return int(zlib.crc32(config.encode()))


def run_seed(seed: int, setting: str, experiment: str, config: str, run: int) -> list[int]:
    """The entropy of one run's generator (stable across versions and evaluation subsets)."""
    return [
        int(seed),
        _SETTING_CODE[setting],
        _EXPERIMENT_CODE[experiment],
        _config_code(experiment, config),
        int(run),
    ]


def evaluation_regions(
    groups: Groups, min_cells: int = 3, max_regions: int = 10
) -> tuple[list[tuple[str, NDArray[np.int64]]], list[str]]:
    """Start regions of experiment ``region``: ``[(label, cells)]`` (attractors ``B_i`` first,
    then transient groups in the analysis' order) with at least ``min_cells`` cells, at most
    ``max_regions`` (largest kept, attractors preferred); and the labels left out."""
    cand: list[tuple[str, NDArray[np.int64], int]] = []
    for a in range(groups.n_attractors):
        cand.append((f"B_{a + 1}", np.flatnonzero(groups.attractor == a).astype(np.int64), 0))
    for k, tg in enumerate(groups.transient_groups):
        cand.append((tg.label, np.flatnonzero(groups.group == k).astype(np.int64), 1))
    ok = [c for c in cand if c[1].size >= min_cells]
    skipped = [c[0] for c in cand if c[1].size < min_cells]
    if len(ok) > max_regions:
        keep = sorted(range(len(ok)), key=lambda i: (ok[i][2], -ok[i][1].size, i))[:max_regions]
        skipped += [ok[i][0] for i in range(len(ok)) if i not in keep]
        ok = [ok[i] for i in sorted(keep)]
    return [(lab, cells) for lab, cells, _ in ok], skipped


@dataclass(eq=False)
class _Context:
    """What every run needs, built once per evaluation."""

    chain: Chain
    groups: Groups
    hmm: CompassHMM
    emission: Emission
    compass: Emission
    model_field: GridField
    layer_field: GridField | None
    pf_diffusivity: float
    cfg: EvaluationConfig


def _truth_field(ctx: _Context, setting: str, rng: np.random.Generator) -> GridField:
    cfg = ctx.cfg
    if setting == "rk4":
        return ctx.model_field
    if setting == "rk4-perturbed":
        return ctx.model_field.perturbed(cfg.perturbation, 1000.0 * cfg.perturbation_km, rng)
    if setting == "rk4-layer":
        if ctx.layer_field is None:
            raise ValueError("setting rk4-layer needs a truth_layer")
        return ctx.layer_field
    raise ValueError(f"no continuous truth field for setting {setting!r}")


def _simulate(ctx: _Context, setting: str, cell: int, steps: int, rng: np.random.Generator) -> SimulatedDrifter:
    cfg = ctx.cfg
    t0 = _record_time(ctx.chain, cfg.start_record)
    if setting == "chain":
        return simulate_chain(
            ctx.chain,
            cell,
            steps,
            rng,
            emission=_chain_compass(ctx),
            start_record=cfg.start_record,
            start_time=t0,
        )
    fld = _truth_field(ctx, setting, rng)
    return simulate_rk4(
        fld,
        cell,
        steps,
        ctx.chain.dt,
        rng,
        diffusivity=cfg.diffusivity,
        substep_s=cfg.substep_s,
        compass=ctx.compass,
        start_record=cfg.start_record,
        boundary=cfg.boundary,
        jitter=True,
        start_time=t0,
        depth_m=ctx.chain.depth,
    )


def _chain_compass(ctx: _Context) -> Emission:
    """Emission for chain sampling: the HMM's kind (true symbol) with the truth's compass noise."""
    return replace(ctx.emission, q=ctx.compass.q)


def _record_time(chain: Chain, record: int) -> Any:
    from datetime import UTC

    from driftloc.simulate import DEFAULT_START_TIME

    times = chain.times
    if times.size and not np.isnat(times[min(record, times.size - 1)]):
        return times[min(record, times.size - 1)].astype("datetime64[s]").item().replace(tzinfo=UTC)
    return DEFAULT_START_TIME


def _estimates(
    ctx: _Context, drifter: SimulatedDrifter, rng: np.random.Generator
) -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Every method's ``(lon, lat)`` track for one drifter."""
    cfg = ctx.cfg
    log = drifter.to_log("eval", end=True)
    rec = cfg.start_record
    out: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    grid = ctx.chain.grid
    check_interval(ctx.chain, log)
    obs = log.observations
    lon0, lat0 = log.start.lon, log.start.lat
    pi_det = start_distribution(grid, lon0, lat0, "deterministic")
    assert log.end is not None
    end_log = end_log_weights(grid, log.end.lon, log.end.lat, "soft", sigma_km=cfg.end_sigma_km)
    # the HMM tracks are Viterbi paths, exactly what localize() returns as Track.cells; calling
    # viterbi() directly skips the forward-backward summaries the evaluation does not use
    wanted = set(cfg.methods)
    for name, pi, end in (
        ("hmm", pi_det, None),
        ("hmm_neighbourhood", start_distribution(grid, lon0, lat0, "neighbourhood", ring=cfg.ring), None),
        ("hmm_uniform", start_distribution(grid, lon0, lat0, "uniform"), None),
        ("hmm_end", pi_det, end_log),
    ):
        if name not in wanted:
            continue
        path = viterbi(ctx.hmm, obs, pi, end_log=end, start_record=rec).path
        out[name] = (grid.lon[path].astype(np.float64), grid.lat[path].astype(np.float64))
    est: Estimate
    if "dead_reckoning" in wanted:
        est = dead_reckoning(
            ctx.model_field,
            log,
            dt=ctx.chain.dt,
            start_record=rec,
            substep_s=cfg.substep_s,
            boundary=cfg.boundary,
        )
        out["dead_reckoning"] = (est.lon, est.lat)
    if "particle_filter" in wanted:
        est = particle_filter(
            ctx.chain,
            log,
            rng,
            field=ctx.model_field,
            emission=ctx.emission,
            n_particles=cfg.particles,
            diffusivity=ctx.pf_diffusivity,
            substep_s=cfg.substep_s,
            start_record=rec,
            boundary=cfg.boundary,
        )
        out["particle_filter"] = (est.lon, est.lat)
    if "straight_line" in wanted:
        est = straight_line(ctx.model_field, log)
        out["straight_line"] = (est.lon, est.lat)
    return out


def _plan(
    cfg: EvaluationConfig, regions: list[tuple[str, NDArray[np.int64]]]
) -> list[tuple[str, str, str, int, int, NDArray[np.int64] | None]]:
    """``(setting, experiment, config, steps, runs, start cells or None = all water)``."""
    plan = []
    for setting in cfg.truth:
        for exp in cfg.experiments:
            if exp == "length":
                for s in cfg.steps:
                    plan.append((setting, exp, str(int(s)), int(s), cfg.runs, None))
            elif exp == "region":
                for label, cells in regions:
                    plan.append((setting, exp, label, cfg.region_steps, cfg.region_runs, cells))
            else:
                plan.append((setting, exp, "start", cfg.start_steps, cfg.start_runs, None))
    return plan


def run_evaluation(
    model: Model | str | Path,
    *,
    runs: int = 50,
    steps: Sequence[int] = (20, 40, 60, 80, 100),
    seed: int = 0,
    truth: str | Sequence[str] = ("chain", "rk4", "rk4-perturbed"),
    progress: bool = True,
    config: EvaluationConfig | None = None,
    truth_layer: Layer | None = None,
    report_dir: str | Path | None = None,
    examples: bool = True,
    **options: Any,
) -> EvaluationReport:
    """Run the paper's three experiments on ``model`` in the given truth settings.

    Args:
        model: a :class:`~driftloc.model.Model` or the path of a saved model directory.
        runs, steps, seed, truth: the main knobs (ignored when ``config`` is given); ``truth``
            is one setting name, a comma-separated string or a sequence (see :data:`SETTINGS`).
        progress: show a tqdm progress bar on stderr.
        config: a full :class:`EvaluationConfig` (overrides the knobs above and ``options``).
        truth_layer: the ROMS layer of the ``rk4-layer`` setting (on the model's grid).
        report_dir: also write the report there (:meth:`EvaluationReport.write`).
        examples: keep one example drifter per setting for the map figure.
        **options: any other :class:`EvaluationConfig` field.

    Returns:
        The :class:`EvaluationReport`.
    """
    from tqdm import tqdm

    from driftloc.model import load_model

    mdl = load_model(model) if isinstance(model, str | Path) else model
    if config is None:
        names = tuple(t.strip() for t in truth.split(",")) if isinstance(truth, str) else tuple(truth)
        config = EvaluationConfig(runs=runs, steps=tuple(int(s) for s in steps), seed=seed, truth=names, **options)
    cfg = config
    chain, groups = mdl.chain, mdl.groups
    if "rk4-layer" in cfg.truth and truth_layer is None:
        raise ValueError("truth setting 'rk4-layer' needs truth_layer (a Layer on the model grid)")
    emission = Emission(q=cfg.q)
    compass = Emission(q=cfg.compass_q)
    model_field = GridField.from_chain(chain)
    layer_field = (
        GridField.from_layer(truth_layer, chain.grid, records=[cfg.truth_record])
        if truth_layer is not None and "rk4-layer" in cfg.truth
        else None
    )
    pf_k = chain_diffusivity(chain, cfg.start_record) if cfg.pf_diffusivity is None else float(cfg.pf_diffusivity)
    ctx = _Context(
        chain=chain,
        groups=groups,
        hmm=CompassHMM(chain, emission),
        emission=emission,
        compass=compass,
        model_field=model_field,
        layer_field=layer_field,
        pf_diffusivity=pf_k,
        cfg=cfg,
    )
    regions, skipped = evaluation_regions(groups, cfg.min_region_cells, cfg.max_regions)
    plan = _plan(cfg, regions)
    total = sum(p[4] for p in plan)
    records: list[RunRecord] = []
    # example map: of the drifters of the middle log length, the one whose true displacement is
    # closest to the median displacement (a typical drifter, chosen without looking at errors)
    candidates: dict[str, list[ExampleTrack]] = {}
    middle = str(sorted(cfg.steps)[len(cfg.steps) // 2])
    t_start = time.perf_counter()
    with tqdm(total=total, disable=not progress, file=sys.stderr, unit="run", desc="evaluate", leave=True) as bar:
        for setting, exp, conf, n_steps, n_runs, cells in plan:
            bar.set_postfix_str(f"{setting} {exp} {conf}", refresh=False)
            for run in range(n_runs):
                rng = np.random.default_rng(run_seed(cfg.seed, setting, exp, conf, run))
                pool_n = chain.n if cells is None else cells.size
                k = int(rng.integers(pool_n))
                cell = k if cells is None else int(cells[k])
                drifter = _simulate(ctx, setting, cell, n_steps, rng)
                est = _estimates(ctx, drifter, rng)
                travel = float(haversine_m(drifter.lon[0], drifter.lat[0], drifter.lon[-1], drifter.lat[-1])) / 1000.0
                off = _off_support(chain, drifter.cells, cfg.start_record)
                for method in cfg.methods:
                    lon, lat = est[method]
                    e = track_errors(drifter.lon, drifter.lat, lon, lat)
                    records.append(
                        RunRecord(
                            setting=setting,
                            experiment=exp,
                            config=conf,
                            run=run,
                            steps=n_steps,
                            start_cell=cell,
                            start_region=groups.label_of(cell),
                            end_region=groups.label_of(int(drifter.cells[-1])),
                            end_cell=int(drifter.cells[-1]),
                            travel_km=travel,
                            off_support=off,
                            method=method,
                            final_km=e.final_km,
                            summed_km=e.summed_km,
                            mean_km=e.mean_km,
                        )
                    )
                if examples and exp == "length" and conf == middle:
                    candidates.setdefault(setting, []).append(
                        ExampleTrack(setting=setting, truth=drifter, estimates=est, travel_km=travel)
                    )
                bar.update(1)
    elapsed = time.perf_counter() - t_start
    info = {
        "name": mdl.meta.name,
        "path": str(mdl.path) if mdl.path else None,
        "checksum": mdl.checksum,
        "n_cells": chain.n,
        "grid_shape": list(chain.grid.shape),
        "dt_s": chain.dt,
        "r": chain.r,
        "rule": chain.rule,
        "integrator": chain.integrator,
        "boundary": chain.boundary,
        "time_varying": chain.time_varying,
        "cell_km": _cell_km(chain),
        "median_speed_ms": float(np.median(np.hypot(chain.u[0], chain.v[0]))),
        "pf_diffusivity": pf_k,
        "groups": groups.summary(),
        "truth_layer": None if layer_field is None else layer_field.name,
    }
    report = EvaluationReport(
        config=cfg,
        model_info=info,
        records=tuple(records),
        regions=tuple(lab for lab, _ in regions),
        skipped_regions=tuple(skipped),
        examples=tuple(_typical(c) for c in candidates.values()),
        elapsed_s=elapsed,
        grid=chain.grid,
        attractor_cells=np.flatnonzero(groups.attractor >= 0).astype(np.int64),
    )
    if report_dir is not None:
        report.write(report_dir)
    return report


def _typical(cands: list[ExampleTrack]) -> ExampleTrack:
    """The candidate whose true displacement is closest to the median (first on ties)."""
    med = float(np.median([c.travel_km for c in cands]))
    return min(cands, key=lambda c: abs(c.travel_km - med))


def _off_support(chain: Chain, cells: NDArray[np.int64], start_record: int) -> float:
    """Fraction of the moves ``cells[t] -> cells[t + 1]`` with zero probability in the chain."""
    if cells.size < 2:
        return 0.0
    bad = 0
    for rec in np.unique([min(start_record + t, len(chain.P) - 1) for t in range(cells.size - 1)]):
        ts = np.flatnonzero(np.minimum(start_record + np.arange(cells.size - 1), len(chain.P) - 1) == rec)
        p = np.asarray(chain.P[int(rec)][cells[ts], cells[ts + 1]]).ravel()
        bad += int(np.count_nonzero(p <= 0))
    return bad / (cells.size - 1)


def _cell_km(chain: Chain) -> float:
    g = chain.grid
    return float(np.median(np.sqrt(g.dx * g.dy))) / 1000.0


# ----------------------------------------------------------------------------------------------
# Calibration of the HMM's own parameters (r, q) on held-out seeds
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CalibrationResult:
    """Grid search over the chain's ``r`` and the emission's ``q``.

    Attributes:
        r_values, q_values: the grid.
        score: ``(len(r_values), len(q_values))`` float64: median over log lengths of the HMM's
            median final-location error (km) on the calibration drifters.
        dead_reckoning: the same score for dead reckoning (does not depend on r or q).
        best_r, best_q: the grid point with the lowest score.
        truth, seed, runs, steps: what the calibration drifters were.
    """

    r_values: tuple[float, ...]
    q_values: tuple[float, ...]
    score: NDArray[np.float64]
    dead_reckoning: float
    best_r: float
    best_q: float
    truth: tuple[str, ...]
    seed: int
    runs: int
    steps: tuple[int, ...]

    def to_markdown(self) -> str:
        """The score grid as a markdown table (rows r, columns q; best in bold)."""
        rows = []
        for i, r in enumerate(self.r_values):
            cells = []
            for j, q in enumerate(self.q_values):
                v = _f(float(self.score[i, j]))
                cells.append(f"**{v}**" if (r, q) == (self.best_r, self.best_q) else v)
            rows.append([f"r = {r:g}", *cells])
        return _table(["", *[f"q = {q:g}" for q in self.q_values]], rows)


def calibrate(
    layer: Layer,
    dt: float,
    *,
    r_values: Sequence[float] = (0.4, 0.6, 0.8, 0.95),
    q_values: Sequence[float] = (0.6, 0.7, 0.8, 0.9),
    truth: Sequence[str] = ("rk4-perturbed",),
    runs: int = 20,
    steps: Sequence[int] = (20, 40, 60, 80, 100),
    seed: int = 1000,
    progress: bool = False,
    chain_options: dict[str, Any] | None = None,
    **options: Any,
) -> CalibrationResult:
    """Choose the HMM's motion certainty ``r`` (a chain parameter) and compass accuracy ``q``.

    For every ``r`` the chain of ``layer`` is rebuilt (``build_chain(layer, dt, r=r,
    **chain_options)``); for every ``q`` experiment ``length`` is run with only the HMM and
    dead reckoning on ``runs`` drifters per length. The drifters depend only on ``seed`` (and
    the grid), so every grid point sees the same truths. Use a ``seed`` different from the
    evaluation's so that the parameters are chosen on other drifters than those reported.
    """
    from driftloc.cellmap import build_chain
    from driftloc.model import make_model

    rs = tuple(float(r) for r in r_values)
    qs = tuple(float(q) for q in q_values)
    score = np.full((len(rs), len(qs)), np.nan, dtype=np.float64)
    dr = float("nan")
    for i, r in enumerate(rs):
        chain = build_chain(layer, dt, r=r, **(chain_options or {}))
        mdl = make_model(chain, name=f"calibration r={r:g}")
        for j, q in enumerate(qs):
            cfg = EvaluationConfig(
                runs=runs,
                steps=tuple(int(s) for s in steps),
                seed=seed,
                truth=tuple(truth),
                experiments=("length",),
                methods=("hmm", "dead_reckoning"),
                q=q,
                **options,
            )
            rep = run_evaluation(mdl, config=cfg, truth_layer=layer, progress=progress, examples=False)
            per_len = [
                [_median(rep.errors(t, "length", c, "hmm", "final_km")) for c in rep.configs("length")]
                for t in cfg.truth
            ]
            score[i, j] = float(np.median(per_len))
            if not math.isfinite(dr):
                dr = float(
                    np.median(
                        [
                            [
                                _median(rep.errors(t, "length", c, "dead_reckoning", "final_km"))
                                for c in rep.configs("length")
                            ]
                            for t in cfg.truth
                        ]
                    )
                )
    bi, bj = np.unravel_index(int(np.nanargmin(score)), score.shape)
    return CalibrationResult(
        r_values=rs,
        q_values=qs,
        score=score,
        dead_reckoning=dr,
        best_r=rs[int(bi)],
        best_q=qs[int(bj)],
        truth=tuple(truth),
        seed=int(seed),
        runs=int(runs),
        steps=tuple(int(s) for s in steps),
    )


# ----------------------------------------------------------------------------------------------
# Markdown
# ----------------------------------------------------------------------------------------------


def _f(x: float, nd: int = 1) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{nd}f}"


def _pct(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100 * x:.0f} %"


def _stats_row(v: NDArray[np.float64]) -> list[str]:
    if v.size == 0:
        return ["0"] + ["–"] * 6
    p = np.percentile(v, [10, 25, 50, 75, 90])
    return [str(v.size), _f(float(np.mean(v)))] + [_f(float(x)) for x in p]


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def bootstrap_interval(
    values: NDArray[np.float64], level: float = 0.9, resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of the median of ``values`` (km); deterministic for a seed."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    meds = np.median(v[rng.integers(0, v.size, size=(resamples, v.size))], axis=1)
    lo, hi = np.percentile(meds, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def _median(v: NDArray[np.float64]) -> float:
    return float(np.median(v)) if v.size else float("nan")


def _markdown(rep: EvaluationReport, image_dir: str | None) -> str:
    cfg, info = rep.config, rep.model_info
    have = [m for m in METHODS if m in cfg.methods]
    fair = [m for m in NO_END_METHODS if m in have]
    out: list[str] = ["# driftloc evaluation report", ""]
    g = info["groups"]
    att = ", ".join(f"{a['label']} {a['cells']}" for a in g["attractors"])
    tgs = ", ".join(f"{t['label']} {t['cells']}" for t in g["transient_groups"])
    step_km = info["median_speed_ms"] * info["dt_s"] / 1000
    out += [
        f"Model `{info['name']}`: {info['n_cells']} water cells of ~{info['cell_km']:.1f} km "
        f"(grid {info['grid_shape'][0]} x {info['grid_shape'][1]}), dt = {info['dt_s']:g} s, "
        f"r = {info['r']:g}, rule `{info['rule']}`, integrator `{info.get('integrator', 'euler')}`, "
        f"median current {info['median_speed_ms']:.2f} m/s "
        f"(~{step_km:.1f} km per step). Attractors (cells): {att}. Transient groups: {tgs}.",
        "",
        f"Seed {cfg.seed}; HMM compass accuracy q = {cfg.q:g}, simulated compass q = {cfg.compass_q:g}; "
        f"truth diffusivity K = {cfg.diffusivity:g} m²/s; perturbation {cfg.perturbation:g} m/s RMS at "
        f"{cfg.perturbation_km:g} km; particle filter {cfg.particles} particles, "
        f"K = {info['pf_diffusivity']:.0f} m²/s; RK4 sub-step {cfg.substep_s:g} s; walls: `{cfg.boundary}`; "
        f"neighbourhood start: ring {cfg.ring}. Wall time {rep.elapsed_s:.0f} s.",
        "",
        "Errors in km: **final** = distance between estimated and true last position; **summed** = sum over "
        "the T positions after each reading (the paper's whole-trajectory error); **mean** = summed / T.",
        "",
        "Settings:",
        "",
    ]
    for s in rep.settings():
        extra = f" ({info['truth_layer']})" if s == "rk4-layer" and info.get("truth_layer") else ""
        out.append(f"- `{s}`: {SETTINGS[s]}{extra}")
    out.append("")
    out += _diagnostics(rep)
    lengths = rep.configs("length")
    if lengths and "dead_reckoning" in have:
        out += ["## Headline: HMM vs dead reckoning, final-location error by log length", ""]
        rows = []
        for s in rep.settings():
            cells = []
            for c in lengths:
                cmp = rep.comparison(s, "dead_reckoning", config=c)
                cells.append(f"{_f(cmp.median_a)} / {_f(cmp.median_b)} ({_pct(cmp.win_rate)})")
            rows.append([f"`{s}`", *cells, "**yes**" if rep.hmm_beats_dead_reckoning(s) else "no"])
        out += [
            "Median final error, HMM / dead reckoning (km), with the share of drifters where the HMM is closer; "
            "last column: is the HMM's median lower at every length?",
            "",
            _table(["setting", *[f"{c} steps" for c in lengths], "HMM lower at every length"], rows),
            "",
        ]
        rows = []
        for s in rep.settings():
            cells = []
            for c in lengths:
                a = rep.errors(s, "length", c, "hmm", "final_km")
                b = rep.errors(s, "length", c, "dead_reckoning", "final_km")
                lo, hi = bootstrap_interval(a - b)
                cells.append(f"{_f(_median(a - b))} [{_f(lo)}, {_f(hi)}]")
            rows.append([f"`{s}`", *cells])
        out += [
            "Paired median of (HMM − dead reckoning) final error, km, with a 90 % bootstrap interval "
            "(2000 resamples of the drifters, fixed seed): negative = HMM closer.",
            "",
            _table(["setting", *[f"{c} steps" for c in lengths]], rows),
            "",
        ]
    if lengths:
        out += ["## How much the HMM beats each baseline (experiment 1, all lengths pooled)", ""]
        out += [
            "Paired over the same drifters: medians, reduction = 1 − median(HMM)/median(baseline), "
            "wins = share of drifters where the HMM's error is smaller (ties count half).",
            "",
        ]
        rows = []
        for s in rep.settings():
            for base in [b for b in ("dead_reckoning", "particle_filter", "hmm_uniform") if b in have]:
                for metric in ("final_km", "summed_km"):
                    cmp = rep.comparison(s, base, metric=metric)
                    rows.append(
                        [
                            f"`{s}`",
                            "HMM",
                            _LABELS[base],
                            metric.removesuffix("_km"),
                            _f(cmp.median_a),
                            _f(cmp.median_b),
                            _pct(cmp.reduction),
                            _pct(cmp.win_rate),
                        ]
                    )
            if "hmm_end" in have and "straight_line" in have:
                cmp = rep.comparison(s, "straight_line", metric="mean_km", method="hmm_end")
                rows.append(
                    [
                        f"`{s}`",
                        "HMM + end fix",
                        _LABELS["straight_line"],
                        "mean",
                        _f(cmp.median_a),
                        _f(cmp.median_b),
                        _pct(cmp.reduction),
                        _pct(cmp.win_rate),
                    ]
                )
        out += [
            _table(
                [
                    "setting",
                    "method",
                    "baseline",
                    "error",
                    "method median",
                    "baseline median",
                    "reduction",
                    "method wins",
                ],
                rows,
            ),
            "",
        ]
        out += ["## Experiment 1: error vs log length", ""]
        for s in rep.settings():
            out += [f"### `{s}`", ""]
            if image_dir is not None:
                out += [f"![error vs length, {s}]({image_dir}/length_{_slug(s)}.png)", ""]
                if "hmm_end" in have:
                    out += [f"![with the end fix, {s}]({image_dir}/endfix_{_slug(s)}.png)", ""]
            for metric in ("final_km", "summed_km", "mean_km"):
                rows = [
                    [_LABELS[m]] + [_f(_median(rep.errors(s, "length", c, m, metric))) for c in lengths] for m in have
                ]
                out += [
                    f"Median {metric.removesuffix('_km')} error (km):",
                    "",
                    _table(["method", *[f"{c} steps" for c in lengths]], rows),
                    "",
                ]
            rows = [
                [c, _LABELS[m], *_stats_row(rep.errors(s, "length", c, m, "final_km"))] for c in lengths for m in fair
            ]
            out += [
                "Final error distribution (km):",
                "",
                _table(["steps", "method", "n", "mean", "p10", "p25", "median", "p75", "p90"], rows),
                "",
            ]
    regions = rep.configs("region")
    if regions:
        out += [f"## Experiment 2: by start region ({cfg.region_steps} steps, {cfg.region_runs} drifters each)", ""]
        if rep.skipped_regions:
            out += [
                f"Left out (fewer than {cfg.min_region_cells} cells, or beyond {cfg.max_regions} regions): "
                f"{', '.join(rep.skipped_regions)}.",
                "",
            ]
        for s in rep.settings():
            out += [f"### `{s}`", ""]
            if image_dir is not None:
                out += [f"![error by region, {s}]({image_dir}/region_{_slug(s)}.png)", ""]
            rows = [
                [c]
                + [
                    f"{_f(_median(rep.errors(s, 'region', c, m, 'final_km')))} / "
                    f"{_f(_median(rep.errors(s, 'region', c, m, 'summed_km')), 0)}"
                    for m in fair
                ]
                for c in regions
            ]
            out += ["Median final / summed error (km):", "", _table(["region", *[_LABELS[m] for m in fair]], rows), ""]
    if rep.configs("start"):
        out += [
            "## Experiment 3: deterministic vs neighbourhood start "
            f"({cfg.start_steps} steps, {cfg.start_runs} drifters, ring {cfg.ring})",
            "",
        ]
        rows = []
        starts = [m for m in ("hmm", "hmm_neighbourhood", "hmm_uniform") if m in have]
        for s in rep.settings():
            for m in starts:
                v = rep.errors(s, "start", "start", m, "final_km")
                sm = rep.errors(s, "start", "start", m, "summed_km")
                rows.append([f"`{s}`", _LABELS[m], *_stats_row(v), _f(_median(sm), 0)])
        out += [
            "Final error (km) and median summed error (km):",
            "",
            _table(["setting", "start", "n", "mean", "p10", "p25", "median", "p75", "p90", "median summed"], rows),
            "",
        ]
        if image_dir is not None:
            out += [f"![deterministic vs neighbourhood, {s}]({image_dir}/start_{_slug(s)}.png)" for s in rep.settings()]
            out.append("")
    if image_dir is not None and rep.examples:
        out += ["## Example tracks", ""]
        out += [f"![example, {ex.setting}]({image_dir}/example_{_slug(ex.setting)}.png)" for ex in rep.examples]
        out.append("")
    return "\n".join(out)


def _diagnostics(rep: EvaluationReport) -> list[str]:
    """Per-setting facts about the simulated truths (experiment 1): how far they went, how often
    they moved where the chain cannot, where they ended."""
    rows = []
    for s in rep.settings():
        recs = rep.select(setting=s, experiment="length", method="hmm")
        if not recs:
            continue
        travel = np.array([r.travel_km for r in recs])
        off = np.array([r.off_support for r in recs])
        end = np.array([r.end_cell for r in recs], dtype=np.int64)
        at_wall = float(np.mean(rep.grid.boundary[end])) if rep.grid is not None else float("nan")
        in_att = float(np.mean([r.end_region.startswith("B_") for r in recs]))
        rows.append(
            [
                f"`{s}`",
                str(len(recs)),
                _f(float(np.median(travel))),
                _pct(float(np.mean(off))),
                _pct(at_wall),
                _pct(in_att),
            ]
        )
    if not rows:
        return []
    return [
        "Simulated truths of experiment 1 (all lengths): median start-to-end displacement, share of "
        "true cell moves with zero probability in the chain (the HMM cannot make them and must explain "
        "them as compass errors), share ending on a wall or grid-edge cell, share ending in an attractor.",
        "",
        _table(
            [
                "setting",
                "drifters",
                "median displacement km",
                "moves off the chain",
                "end at wall/edge",
                "end in attractor",
            ],
            rows,
        ),
        "",
    ]


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in s)


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------

_COLOURS = {
    "hmm": "#1f77b4",
    "hmm_neighbourhood": "#17becf",
    "hmm_uniform": "#9467bd",
    "hmm_end": "#2ca02c",
    "dead_reckoning": "#d62728",
    "particle_filter": "#ff7f0e",
    "straight_line": "#7f7f7f",
}


def _grouped_boxes(
    ax: Any,
    groups: list[str],
    methods: Sequence[str],
    data: dict[tuple[str, str], NDArray[np.float64]],
    ylabel: str,
) -> None:
    k = len(methods)
    width = 0.8 / k
    for mi, m in enumerate(methods):
        pos = [gi + (mi - (k - 1) / 2) * width for gi in range(len(groups))]
        vals = [data[(g, m)] if data[(g, m)].size else np.array([np.nan]) for g in groups]
        bp = ax.boxplot(
            vals,
            positions=pos,
            widths=width * 0.9,
            patch_artist=True,
            showfliers=True,
            flierprops={"markersize": 2},
        )
        for b in bp["boxes"]:
            b.set_facecolor(_COLOURS[m])
            b.set_alpha(0.75)
        for med in bp["medians"]:
            med.set_color("black")
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(groups)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)


def write_figures(rep: EvaluationReport, out_dir: Path) -> dict[str, Path]:
    """Box plots like the paper's figures (per setting) and example-track maps, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    files: dict[str, Path] = {}

    def legend(fig: Any, methods: Sequence[str]) -> None:
        fig.legend(
            handles=[Patch(facecolor=_COLOURS[m], alpha=0.75, label=_LABELS[m]) for m in methods],
            loc="upper center",
            ncol=len(methods),
            frameon=False,
            fontsize=8,
        )

    have = set(rep.config.methods)
    specs = (
        ("length", "length", NO_END_METHODS, ("final_km", "summed_km"), "compass readings (steps)"),
        ("region", "region", NO_END_METHODS, ("final_km", "summed_km"), "start region"),
        ("start", "start", ("hmm", "hmm_neighbourhood", "hmm_uniform"), ("final_km", "summed_km"), ""),
        (
            "endfix",
            "length",
            ("hmm", "hmm_end", "straight_line", "particle_filter"),
            ("mean_km", "final_km"),
            "compass readings (steps)",
        ),
    )
    titles = {
        "final_km": "final-location error",
        "summed_km": "whole-trajectory (summed) error",
        "mean_km": "mean per-step error",
    }
    for s in rep.settings():
        for name, exp, wanted, metrics, xl in specs:
            cfgs = rep.configs(exp)
            methods = [m for m in wanted if m in have]
            if not cfgs or len(methods) < 2:
                continue
            labels = cfgs if exp != "start" else [f"{rep.config.start_steps} steps"]
            fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
            for ax, metric in zip(axes, metrics, strict=True):
                data = {
                    (lab, m): rep.errors(s, exp, c, m, metric)
                    for lab, c in zip(labels, cfgs, strict=True)
                    for m in methods
                }
                _grouped_boxes(ax, labels, methods, data, "km")
                ax.set_title(titles[metric], fontsize=10)
                ax.set_xlabel(xl)
            legend(fig, methods)
            fig.suptitle(f"{s}: {SETTINGS[s]}", fontsize=9, y=0.01, va="bottom")
            fig.tight_layout(rect=(0, 0.04, 1, 0.92))
            p = out_dir / f"{name}_{_slug(s)}.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            files[f"{name}_{s}"] = p
    for ex in rep.examples:
        fig, ax = plt.subplots(figsize=(6.5, 6.5))
        d = ex.truth
        g = rep.grid
        if g is not None:
            ax.scatter(g.lon, g.lat, s=5, color="#c6dbef", marker="s", lw=0, zorder=0, label="water cells")
            if rep.attractor_cells is not None and 0 < rep.attractor_cells.size <= 0.2 * g.n:
                a = rep.attractor_cells
                ax.scatter(
                    g.lon[a], g.lat[a], s=9, color="#6a3d9a", marker="s", lw=0, zorder=1, label="attractor cells"
                )
        ax.plot(d.lon, d.lat, "k-", lw=2.0, label="truth", zorder=5)
        for m in [m for m in ("hmm", "dead_reckoning", "particle_filter", "hmm_end") if m in ex.estimates]:
            lon, lat = ex.estimates[m]
            ax.plot(lon, lat, "-", color=_COLOURS[m], lw=1.3, label=_LABELS[m])
        ax.plot(d.lon[0], d.lat[0], "o", color="gold", mec="k", ms=8, label="start")
        ax.plot(d.lon[-1], d.lat[-1], "s", color="lime", mec="k", ms=7, label="true end")
        lons = np.concatenate([d.lon, *[ex.estimates[m][0] for m in ex.estimates]])
        lats = np.concatenate([d.lat, *[ex.estimates[m][1] for m in ex.estimates]])
        pad_lat = max(0.3 * float(np.ptp(lats)), 0.15)
        pad_lon = max(0.3 * float(np.ptp(lons)), 0.2)
        ax.set_xlim(float(lons.min()) - pad_lon, float(lons.max()) + pad_lon)
        ax.set_ylim(float(lats.min()) - pad_lat, float(lats.max()) + pad_lat)
        ax.set_xlabel("longitude (°E)")
        ax.set_ylabel("latitude (°N)")
        ax.set_title(f"{ex.setting}: {d.n_steps} steps, a typical drifter ({ex.travel_km:.0f} km)", fontsize=10)
        ax.set_aspect(1.0 / max(np.cos(np.deg2rad(float(np.mean(d.lat)))), 1e-3), adjustable="box")
        ax.xaxis.set_major_locator(plt.MaxNLocator(4))
        ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        p = out_dir / f"example_{_slug(ex.setting)}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files[f"example_{ex.setting}"] = p
    return files


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------


def _int_list(text: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from exc
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return vals


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``driftloc evaluate`` on an argparse subparsers object; returns its parser."""
    p = subparsers.add_parser(
        "evaluate",
        help="reproduce the paper's experiments with baselines; write CSV, markdown and plots",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--model", required=True, help="model directory (driftloc build)")
    p.add_argument("--runs", type=int, default=50, help="drifters per log length (default 50)")
    p.add_argument(
        "--steps",
        type=_int_list,
        default=(20, 40, 60, 80, 100),
        help="comma-separated log lengths (default 20,40,60,80,100)",
    )
    p.add_argument("--report", required=True, help="output directory of the report")
    p.add_argument("--seed", type=int, default=0, help="base random seed (default 0)")
    p.add_argument(
        "--truth",
        default="chain,rk4,rk4-perturbed",
        help="comma-separated truth settings: " + ", ".join(SETTINGS) + " (default chain,rk4,rk4-perturbed)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a small smoke-test evaluation (5 runs, lengths 10,20, 200 particles)",
    )
    p.add_argument("--truth-roms", default=None, help="ROMS file on the model grid for the rk4-layer setting")
    p.add_argument(
        "--truth-record",
        type=int,
        default=0,
        help="record of --truth-roms used as the true field (default 0)",
    )
    p.add_argument(
        "--depth",
        type=float,
        default=None,
        help="depth in m of the --truth-roms layer (default: the model's)",
    )
    p.add_argument("--particles", type=int, default=None, help="particle-filter particles")
    p.add_argument("--q", type=float, default=None, help="HMM compass accuracy q (default 0.8)")
    p.add_argument(
        "--perturbation",
        type=float,
        default=None,
        help="RMS speed of the rk4-perturbed perturbation, m/s (default 0.1)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cli_evaluate)
    return p


def _cli_evaluate(args: argparse.Namespace) -> int:
    from driftloc.errors import DriftlocError
    from driftloc.model import load_model

    try:
        mdl = load_model(args.model)
        truth = tuple(t.strip() for t in str(args.truth).split(",") if t.strip())
        layer = None
        if args.truth_roms:
            from driftloc.roms import read_layer

            depth = mdl.meta.depth if args.depth is None else args.depth
            layer = read_layer(args.truth_roms, depth=depth)
            if "rk4-layer" not in truth:
                truth = (*truth, "rk4-layer")
        opts: dict[str, Any] = {
            "truth": truth,
            "seed": args.seed,
            "truth_record": args.truth_record,
        }
        for name in ("particles", "q", "perturbation"):
            if getattr(args, name) is not None:
                opts[name] = getattr(args, name)
        if args.quick:
            cfg = EvaluationConfig.quick(**opts)
        else:
            cfg = EvaluationConfig(runs=args.runs, steps=tuple(args.steps), **opts)
        rep = run_evaluation(mdl, config=cfg, truth_layer=layer, progress=not args.no_progress)
        files = rep.write(args.report)
    except (DriftlocError, ValueError, OSError) as exc:
        print(f"driftloc evaluate: error: {exc}", file=sys.stderr)
        return 2
    for s in rep.settings():
        verdict = "below" if rep.hmm_beats_dead_reckoning(s) else "NOT below"
        print(f"{s}: HMM median final error {verdict} dead reckoning's at every log length")
    print(f"report: {files['markdown']} ({len(rep.records)} rows in {files['csv'].name}, {rep.elapsed_s:.0f} s)")
    return 0
