"""Evaluation: metrics, baselines, the report (CSV, markdown, PNG), reproducibility, the CLI."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from driftloc.baselines import chain_diffusivity, dead_reckoning, particle_filter, straight_line
from driftloc.cellmap import build_chain
from driftloc.evaluate import (
    CSV_FIELDS,
    METHODS,
    Comparison,
    EvaluationConfig,
    add_cli,
    evaluation_regions,
    run_evaluation,
    track_errors,
)
from driftloc.fields import two_sinks, uniform_drift
from driftloc.flow import GridField
from driftloc.geo import EARTH_RADIUS_M
from driftloc.hmm import CompassHMM, Emission, start_distribution, viterbi
from driftloc.model import make_model, save_model
from driftloc.simulate import PERFECT_COMPASS, simulate_rk4

KM_PER_DEG = np.pi * EARTH_RADIUS_M / 180.0 / 1000.0  # great-circle km per degree


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    chain = build_chain(two_sinks(15, 21, speed=0.1), dt=6000.0, littoral=0)
    return save_model(make_model(chain, name="tiny"), tmp_path_factory.mktemp("m") / "tiny")


def test_track_errors_known_values():
    # points on the equator: 1 degree of longitude is KM_PER_DEG km
    true_lon = np.array([0.0, 1.0, 2.0, 3.0])
    est_lon = np.array([0.0, 1.0, 3.0, 5.0])
    lat = np.zeros(4)
    e = track_errors(true_lon, lat, est_lon, lat)
    assert e.final_km == pytest.approx(2 * KM_PER_DEG, rel=1e-12)
    assert e.summed_km == pytest.approx(3 * KM_PER_DEG, rel=1e-12)
    assert e.mean_km == pytest.approx(KM_PER_DEG, rel=1e-12)
    same = track_errors(true_lon, lat, true_lon, lat)
    assert same.final_km == same.summed_km == same.mean_km == 0.0
    with pytest.raises(ValueError):
        track_errors([0.0], [0.0], [0.0], [0.0])
    with pytest.raises(ValueError):
        track_errors(true_lon, lat, est_lon[:3], lat[:3])


def test_comparison_is_paired():
    a = np.array([1.0, 2.0, 3.0, 10.0])
    b = np.array([2.0, 2.0, 5.0, 4.0])
    c = Comparison.of(a, b)
    assert c.n == 4 and c.median_a == 2.5 and c.median_b == 3.0
    assert c.win_rate == pytest.approx((1 + 0.5 + 1 + 0) / 4)
    assert c.reduction == pytest.approx(1 - 2.5 / 3.0)
    assert c.median_difference == pytest.approx(np.median(a - b))


def test_baselines_in_uniform_drift():
    chain = build_chain(uniform_drift(12, 30, u=0.2, cell_m=1000.0), dt=5000.0, littoral=0)
    f = GridField.from_chain(chain)
    d = simulate_rk4(
        f, int(chain.grid.id_map[6, 2]), 10, 5000.0, np.random.default_rng(0), diffusivity=0.0, compass=PERFECT_COMPASS
    )
    log = d.to_log(end=True)
    dr = dead_reckoning(f, log, dt=5000.0)
    np.testing.assert_allclose(dr.x, d.x, atol=1e-6)  # same field, no diffusion: exact
    line = straight_line(f, log)
    np.testing.assert_allclose(line.x[[0, -1]], d.x[[0, -1]], atol=1e-6)
    np.testing.assert_allclose(np.diff(line.x), np.diff(line.x)[0])
    with pytest.raises(ValueError):
        straight_line(f, d.to_log())
    pf = particle_filter(chain, log, np.random.default_rng(1), field=f, n_particles=300, emission=Emission(q=0.9))
    assert pf.ess is not None and pf.ess.shape == (11,)
    # 10 km of drift on 1 km cells: the filter stays within about a cell (lagging particles read
    # "idle" and are dropped, so it tends to run slightly ahead)
    assert track_errors(d.lon, d.lat, pf.lon, pf.lat).final_km < 1.5
    # a deterministic chain has no spread; a spreading one has a positive diffusivity
    assert chain_diffusivity(
        build_chain(uniform_drift(12, 30), dt=5000.0, r=1.0, rule="image", littoral=0)
    ) == pytest.approx(0.0)
    assert chain_diffusivity(chain) > 0


def test_hmm_beats_dead_reckoning_in_a_favourable_setting():
    """The forecast says east, the ocean flows north: dead reckoning is led astray while the
    compass (reading N, with the default compass noise) pulls the HMM along the true track.

    Favourable by construction: the true moves (one cell north per step) are in the chain's
    support. (Moves the chain cannot make, e.g. westward ones here, the HMM can only explain as
    compass errors; see docs/evaluation.md.)"""
    ny, nx = 30, 30
    chain = build_chain(uniform_drift(ny, nx, u=0.2, v=0.0, cell_m=1000.0), dt=5000.0, littoral=0)
    model_f = GridField.from_chain(chain)
    truth_f = model_f.with_velocity(np.zeros_like(model_f.u), np.full_like(model_f.v, 0.2), name="northward ocean")
    hmm = CompassHMM(chain)
    g = chain.grid
    hmm_err, dr_err, exact_err = [], [], []
    for run in range(8):
        rng = np.random.default_rng(run)
        start = int(g.id_map[3 + run % 3, 5 + run])
        d = simulate_rk4(truth_f, start, 15, 5000.0, rng, diffusivity=1.0)
        log = d.to_log()
        pi = start_distribution(g, log.start.lon, log.start.lat)
        path = viterbi(hmm, log.observations, pi).path
        hmm_err.append(track_errors(d.lon, d.lat, g.lon[path], g.lat[path]).final_km)
        dr = dead_reckoning(model_f, log, dt=5000.0)
        dr_err.append(track_errors(d.lon, d.lat, dr.lon, dr.lat).final_km)
        # the pure northward drift read by a perfect compass: the HMM follows it cell by cell
        d = simulate_rk4(
            truth_f, start, 15, 5000.0, np.random.default_rng(run), diffusivity=0.0, compass=PERFECT_COMPASS
        )
        path = viterbi(hmm, d.readings, pi).path
        exact_err.append(track_errors(d.lon, d.lat, g.lon[path], g.lat[path]).final_km)
    hmm_err, dr_err = np.array(hmm_err), np.array(dr_err)
    assert np.median(hmm_err) < 0.3 * np.median(dr_err)
    assert np.all(hmm_err < dr_err)
    assert np.max(exact_err) < 0.5  # the true cells, after 15 km of drift


def test_evaluation_regions(tiny_model):
    regs, skipped = evaluation_regions(tiny_model.groups, min_cells=1)
    labels = [lab for lab, _ in regs]
    assert labels[0] == "B_1" and "B(1)" in labels and skipped == []
    for lab, cells in regs:
        assert all(tiny_model.groups.label_of(int(c)) == lab for c in cells[:5])
    regs, skipped = evaluation_regions(tiny_model.groups, min_cells=10_000)
    assert regs == [] and set(skipped) == set(labels)


def _parser():
    p = argparse.ArgumentParser(prog="driftloc")
    add_cli(p.add_subparsers(dest="command"))
    return p


def test_cli_evaluate_writes_a_reproducible_report(tiny_model, tmp_path, capsys):
    base = [
        "evaluate",
        "--model",
        str(tiny_model.path),
        "--runs",
        "2",
        "--steps",
        "4,8",
        "--quick",
        "--no-progress",
        "--particles",
        "50",
    ]
    args = _parser().parse_args([*base, "--report", str(tmp_path / "a")])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "dead reckoning" in out
    a = tmp_path / "a"
    csv_text = (a / "runs.csv").read_text()
    header, *rows = csv_text.strip().splitlines()
    assert header.split(",") == list(CSV_FIELDS)
    cfg = EvaluationConfig.quick()
    regions, _ = evaluation_regions(tiny_model.groups, cfg.min_region_cells, cfg.max_regions)
    per_setting = len(cfg.steps) * cfg.runs + len(regions) * cfg.region_runs + cfg.start_runs
    assert len(rows) == 3 * per_setting * len(METHODS)
    md = (a / "summary.md").read_text()
    assert "## Headline" in md and "| `rk4-perturbed` |" in md and "Experiment 3" in md
    pngs = sorted(p.name for p in a.glob("*.png"))
    assert "length_rk4_perturbed.png" in pngs and "region_chain.png" in pngs
    assert "start_rk4.png" in pngs and "example_rk4.png" in pngs
    assert all((a / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    # same seed: identical CSV; another seed: a different one (API, without the figures)
    cfg = EvaluationConfig.quick(particles=50)
    assert run_evaluation(tiny_model, config=cfg, progress=False, examples=False).to_csv() == csv_text
    other = EvaluationConfig.quick(particles=50, seed=1)
    assert run_evaluation(tiny_model, config=other, progress=False, examples=False).to_csv() != csv_text


def test_run_evaluation_api(tiny_model):
    rep = run_evaluation(
        tiny_model,
        runs=3,
        steps=(5,),
        truth="chain,rk4-perturbed",
        progress=False,
        experiments=("length",),
        particles=40,
    )
    assert rep.settings() == ["chain", "rk4-perturbed"]
    assert rep.configs("length") == ["5"]
    v = rep.errors("chain", "length", "5", "hmm", "final_km")
    assert v.shape == (3,) and np.all(v >= 0)
    # per-run seeds do not depend on what else is evaluated
    solo = run_evaluation(
        tiny_model, runs=3, steps=(5,), truth="rk4-perturbed", progress=False, experiments=("length",), particles=40
    )
    np.testing.assert_array_equal(
        solo.errors("rk4-perturbed", "length", "5", "hmm", "summed_km"),
        rep.errors("rk4-perturbed", "length", "5", "hmm", "summed_km"),
    )
    with pytest.raises(ValueError, match="truth_layer"):
        run_evaluation(tiny_model, runs=1, steps=(3,), truth="rk4-layer", progress=False)
    with pytest.raises(ValueError, match="unknown truth"):
        run_evaluation(tiny_model, runs=1, steps=(3,), truth="nonsense", progress=False)


def test_cli_rejects_bad_steps():
    with pytest.raises(SystemExit):
        _parser().parse_args(["evaluate", "--model", "m", "--report", "r", "--steps", "0,x"])
