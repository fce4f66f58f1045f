"""Running an evaluation: the plan of drifters, their seeds, and every method on every drifter.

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

Every run draws its random numbers from ``numpy.random.default_rng([seed, setting, experiment,
config, run])`` (stable integer codes), in this order: the start cell, the ocean's drift, the
compass, then the methods in ``config.methods`` order. So a report is reproducible run by run,
whatever else is evaluated alongside: the same seed gives an identical CSV.
"""

from __future__ import annotations

import sys
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from driftloc.analysis import Groups
from driftloc.cellmap import Chain
from driftloc.errors import ImpossibleLogError, LeftDomainError
from driftloc.evaluation.config import EvaluationConfig
from driftloc.evaluation.methods import BUILTIN_METHODS, Estimate, Estimator, Method, MethodContext, filter_diffusivity
from driftloc.evaluation.metrics import coverage, displacement_km, off_support, track_errors
from driftloc.evaluation.report import write_report
from driftloc.evaluation.results import EvaluationReport, ExampleTrack, RunRecord
from driftloc.evaluation.truth import SETTINGS, Compass, Ocean, Setting, TruthContext
from driftloc.flow import GridField
from driftloc.hmm import CompassHMM, Emission
from driftloc.layer import Layer
from driftloc.model import Model
from driftloc.simulate import TrueTrack, record_time

DEFAULT_CONFIG = EvaluationConfig()
#: stable integer codes of the experiments in the per-run seeds (never reuse or renumber)
EXPERIMENT_CODES = {"length": 1, "region": 2, "start": 3}


def _config_code(experiment: str, config: str) -> int:
    if experiment == "length":
        return int(config)
    return int(zlib.crc32(config.encode()))


def run_seed(seed: int, setting: str | Setting, experiment: str, config: str, run: int) -> list[int]:
    """The entropy of one run's generator (stable across versions and evaluation subsets);
    ``setting`` is a built-in setting's name or any :class:`Setting`."""
    code = setting.code if isinstance(setting, Setting) else SETTINGS[setting].code
    return [int(seed), int(code), EXPERIMENT_CODES[experiment], _config_code(experiment, config), int(run)]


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


@dataclass(frozen=True)
class PlanItem:
    """One configuration of one experiment in one setting: ``runs`` drifters of ``steps``
    readings starting uniformly in ``cells`` (``None``: all water)."""

    setting: str
    experiment: str
    config: str
    steps: int
    runs: int
    cells: NDArray[np.int64] | None


def plan(cfg: EvaluationConfig, regions: list[tuple[str, NDArray[np.int64]]]) -> list[PlanItem]:
    """Every configuration to run, in evaluation (and CSV) order."""
    out = []
    for setting in cfg.truth:
        for exp in cfg.experiments:
            if exp == "length":
                out += [PlanItem(setting, exp, str(int(s)), int(s), cfg.runs, None) for s in cfg.steps]
            elif exp == "region":
                out += [PlanItem(setting, exp, lab, cfg.region_steps, cfg.region_runs, c) for lab, c in regions]
            else:
                out.append(PlanItem(setting, exp, "start", cfg.start_steps, cfg.start_runs, None))
    return out


def _catalogue(
    cfg: EvaluationConfig, plugins: Sequence[Setting | Method]
) -> tuple[dict[str, Setting], dict[str, Method]]:
    """The settings and methods ``cfg`` names, from the built-ins and ``plugins``."""
    settings: dict[str, Setting] = dict(SETTINGS)
    methods: dict[str, Method] = dict(BUILTIN_METHODS)
    for p in plugins:
        if not isinstance(p, Setting | Method):
            raise TypeError(f"plugins must be Setting or Method objects, got {type(p).__name__}")
        table: dict[str, Any] = settings if isinstance(p, Setting) else methods
        if p.name in table:
            raise ValueError(f"plugin {p.name!r} has the name of a built-in or another plugin")
        table[p.name] = p
    bad = [t for t in cfg.truth if t not in settings]
    if bad:
        raise ValueError(f"unknown truth setting(s) {bad}; choose from {list(settings)}")
    bad = [m for m in cfg.methods if m not in methods]
    if bad:
        raise ValueError(f"methods must be a subset of {list(methods)} including 'hmm', got {cfg.methods}")
    return {t: settings[t] for t in cfg.truth}, {m: methods[m] for m in cfg.methods}


def run_evaluation(
    model: Model | str | Path,
    config: EvaluationConfig = DEFAULT_CONFIG,
    *,
    truth_layer: Layer | None = None,
    plugins: Sequence[Setting | Method] = (),
    report_dir: str | Path | None = None,
    examples: bool = True,
    progress: bool = True,
) -> EvaluationReport:
    """Run the paper's three experiments on ``model`` as ``config`` says.

    Args:
        model: a :class:`~driftloc.model.Model` or the path of a saved model directory.
        config: everything that determines the evaluation (:class:`EvaluationConfig`;
            :meth:`EvaluationConfig.quick` for a smoke test).
        truth_layer: the ROMS layer of the ``rk4-layer``, ``rk4-forecast`` and ``later-day``
            settings (on the model's grid).
        plugins: more truth settings and methods, available by name in ``config.truth`` and
            ``config.methods`` beside the built-ins.
        report_dir: also write the report there (:func:`~driftloc.evaluation.report.write_report`).
        examples: keep one example drifter per setting for the map figure.
        progress: show a tqdm progress bar on stderr.

    Returns:
        The :class:`EvaluationReport`.
    """
    from tqdm import tqdm

    from driftloc.model import load_model

    loaded = load_model(model) if isinstance(model, str | Path) else model
    cfg = config
    setting_specs, method_specs = _catalogue(cfg, plugins)
    chain, groups = loaded.chain, loaded.groups
    emission = Emission(q=cfg.q)
    model_field = GridField.from_chain(chain)
    tctx = TruthContext(chain, model_field, truth_layer, cfg, record_time(chain.times, cfg.start_record))
    truths = {}
    for name, s in setting_specs.items():
        try:
            truths[name] = (s.ocean(tctx), s.compass(tctx))
        except ValueError as exc:
            raise ValueError(f"truth setting {name!r}: {exc}") from exc
    mctx = MethodContext(chain, CompassHMM(chain, emission), emission, model_field, cfg)
    estimators = {name: m.prepare(mctx) for name, m in method_specs.items()}
    regions, skipped = evaluation_regions(groups, cfg.min_region_cells, cfg.max_regions)
    items = plan(cfg, regions)
    records: list[RunRecord] = []
    # example map: of the drifters of the middle log length, the one whose true displacement is
    # closest to the median displacement (a typical drifter, chosen without looking at errors)
    candidates: dict[str, list[ExampleTrack]] = {}
    redrawn = {"left_domain": 0, "impossible": 0}
    t_start = time.perf_counter()
    bar = tqdm(total=sum(p.runs for p in items), disable=not progress, file=sys.stderr, unit="run", desc="evaluate")
    with bar:
        for item in items:
            bar.set_postfix_str(f"{item.setting} {item.experiment} {item.config}", refresh=False)
            ocean, compass = truths[item.setting]
            for run in range(item.runs):
                rng = np.random.default_rng(
                    run_seed(cfg.seed, setting_specs[item.setting], item.experiment, item.config, run)
                )
                cell, track, est = _draw(item, chain.n, ocean, compass, estimators, rng, redrawn)
                travel = displacement_km(track.lon, track.lat)
                off = off_support(chain, track.cells, cfg.start_record)
                end_cell = int(track.cells[-1])
                for method, e in est.items():
                    err = track_errors(track.lon, track.lat, e.lon, e.lat)
                    records.append(
                        RunRecord(
                            setting=item.setting,
                            experiment=item.experiment,
                            config=item.config,
                            run=run,
                            steps=item.steps,
                            start_cell=cell,
                            start_region=groups.label_of(cell),
                            end_region=groups.label_of(end_cell),
                            end_cell=end_cell,
                            travel_km=travel,
                            off_support=off,
                            method=method,
                            final_km=err.final_km,
                            summed_km=err.summed_km,
                            mean_km=err.mean_km,
                            coverage=float("nan") if e.credible is None else coverage(track.cells, e.credible),
                        )
                    )
                if examples and item.experiment == "length" and item.config == cfg.middle_steps:
                    candidates.setdefault(item.setting, []).append(ExampleTrack(item.setting, track, est, travel))
                bar.update(1)
    elapsed = time.perf_counter() - t_start
    report = EvaluationReport(
        config=cfg,
        model_info={
            **_model_info(loaded, cfg, {name: o.detail for name, (o, _) in truths.items() if o.detail}),
            "redrawn": redrawn,
        },
        records=tuple(records),
        regions=tuple(lab for lab, _ in regions),
        skipped_regions=tuple(skipped),
        examples=tuple(_typical(c) for c in candidates.values()),
        elapsed_s=elapsed,
        grid=chain.grid,
        attractor_cells=np.flatnonzero(groups.attractor >= 0).astype(np.int64),
        setting_specs=setting_specs,
        method_specs=method_specs,
    )
    if report_dir is not None:
        write_report(report, report_dir)
    return report


#: start cells tried per run before the evaluation gives up (open edges: see :func:`_draw`)
MAX_DRAWS = 100


def _draw(
    item: PlanItem,
    n_cells: int,
    ocean: Ocean,
    compass: Compass,
    estimators: dict[str, Estimator],
    rng: np.random.Generator,
    redrawn: dict[str, int],
) -> tuple[int, TrueTrack, dict[str, Estimate]]:
    """One drifter of ``item``: a start cell of its region, the true track and every method's
    estimate. With open edges a drifter may leave the domain (no truth after that:
    :class:`~driftloc.errors.LeftDomainError`), or its log may be impossible under the model
    (the chain sends all the mass of its cells out while the truth stays); another start cell
    is drawn then, and ``redrawn`` counts why. A closed model never redraws, so each of its runs
    draws exactly the random numbers of :func:`run_seed`'s order."""
    cells = item.cells
    for _ in range(MAX_DRAWS):
        k = int(rng.integers(n_cells if cells is None else cells.size))
        cell = k if cells is None else int(cells[k])
        try:
            track = ocean.drift(cell, item.steps, rng)
            log = compass.read(track, rng)
            return cell, track, {name: estimate(log, rng) for name, estimate in estimators.items()}
        except LeftDomainError:
            redrawn["left_domain"] += 1
        except ImpossibleLogError:
            redrawn["impossible"] += 1
    raise ValueError(
        f"{MAX_DRAWS} drifters of {item.setting}/{item.experiment}/{item.config} in a row left the domain or "
        f"were impossible under the model ({redrawn})"
    )


def _model_info(model: Model, cfg: EvaluationConfig, truth_details: dict[str, str]) -> dict[str, Any]:
    chain = model.chain
    return {
        "name": model.meta.name,
        "path": str(model.path) if model.path else None,
        "checksum": model.checksum,
        "n_cells": chain.n,
        "grid_shape": list(chain.grid.shape),
        "dt_s": chain.dt,
        "r": chain.r,
        "rule": chain.rule,
        "integrator": chain.integrator,
        "boundary": chain.boundary,
        "time_varying": chain.time_varying,
        "cell_km": cell_km(chain),
        "median_speed_ms": float(np.median(np.hypot(chain.u[0], chain.v[0]))),
        "pf_diffusivity": filter_diffusivity(chain, cfg),
        "groups": model.groups.summary(),
        "truth_details": truth_details,
    }


def _typical(cands: list[ExampleTrack]) -> ExampleTrack:
    """The candidate whose true displacement is closest to the median (first on ties)."""
    med = float(np.median([c.travel_km for c in cands]))
    return min(cands, key=lambda c: abs(c.travel_km - med))


def cell_km(chain: Chain) -> float:
    """Median cell size of the chain's grid in km (geometric mean of the two sides)."""
    g = chain.grid
    return float(np.median(np.sqrt(g.dx * g.dy))) / 1000.0
