"""``driftloc demo``: the whole pipeline on the shipped WCOFS sample, end to end.

1. build the model of the sample's surface layer (dt 12 h) and analyse it (attractors and
   metastable regions);
2. simulate a handful of drifters in continuous space (RK4 + diffusion) in a *perturbed* field,
   so the model is tested on tracks it did not generate (the forecast is never the real ocean),
   their compass read from the true motion with a noisy, biased heading compass with gaps (the
   headline setting of docs/evaluation.md, not the HMM's own noise model);
3. localize each from its log with the HMM (with and without the surfacing fix), dead reckoning
   (and dead reckoning corrected to the fix, the fair baseline of the end-fix HMM) and the
   particle filter;
4. print the first drifter's errors and the medians over all in km, and the metastable region
   the first drifter ends in; write the first drifter's track (GeoJSON) and PNG maps, the track
   map zoomed on it.
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import UTC
from pathlib import Path
from typing import Any

import numpy as np

from driftloc.build import build_model
from driftloc.evaluation.config import EvaluationConfig
from driftloc.evaluation.methods import dead_reckoning, end_corrected, particle_filter
from driftloc.evaluation.metrics import TrackErrors, track_errors
from driftloc.evaluation.truth.headings import HeadingCompass, HeadingNoise
from driftloc.flow import GridField
from driftloc.hmm import CompassHMM, Track, localize
from driftloc.log import CompassLog
from driftloc.model import Model
from driftloc.plot import plot_regions
from driftloc.sample import SAMPLE_DEPTH_M, SAMPLE_DT_S, sample_path
from driftloc.simulate import rk4_track
from driftloc.timeline import iso


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def pick_start(model: Model, rng: np.random.Generator) -> int:
    """An offshore start cell in the boundary region, away from the domain edge."""
    g = model.chain.grid
    interior = ~g.boundary & (model.groups.attractor < 0)
    ny, nx = g.shape
    margin = (g.iy > 5) & (g.iy < ny - 6) & (g.ix > 3) & (g.ix < nx - 8)
    cand = np.flatnonzero(interior & margin)
    if cand.size == 0:
        cand = np.flatnonzero(interior) if interior.any() else np.arange(g.n)
    return int(rng.choice(cand))


def _line(lon: np.ndarray, lat: np.ndarray, name: str) -> dict[str, Any]:
    return {
        "type": "Feature",
        "geometry": {
            "type": "LineString",
            "coordinates": [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)],
        },
        "properties": {"name": name},
    }


#: the demo's methods, in the printed order: what each uses is in docs/evaluation.md
DEMO_METHODS: tuple[str, ...] = ("hmm", "hmm_end_fix", "dead_reckoning", "dead_reckoning_end_fix", "particle_filter")


def _drifter(
    model: Model, model_field: GridField, steps: int, perturbation: float, rng: np.random.Generator, k: int
) -> tuple[Any, CompassLog]:
    """One simulated drifter: RK4 + 10 m2/s diffusion in the forecast field plus a fresh
    perturbation, read by the heading compass of the headline setting (not the HMM's noise)."""
    truth_field = model_field.perturbed(perturbation, 20_000.0, rng)
    start = pick_start(model, rng)
    # the drift starts at the model's record time, so the log also matches the model in the service
    t0 = model.chain.times[0].astype("datetime64[s]").item().replace(tzinfo=UTC)
    track = rk4_track(
        truth_field, start, steps, model.chain.dt, rng, diffusivity=10.0, jitter=True, depth_m=model.meta.depth, start_time=t0
    )
    cfg = EvaluationConfig()
    noise = HeadingNoise(cfg.heading_sigma_deg, cfg.heading_bias_deg, cfg.declination_error_deg, cfg.heading_missing)
    log = HeadingCompass(model.chain.grid, noise, log_id=f"demo-{k + 1:04d}").read(track, rng)
    return track, log


def run_demo(
    out: str | Path = "demo-output",
    steps: int = 40,
    seed: int = 7,
    perturbation: float = 0.05,
    drifters: int = 5,
    particles: int = 500,
) -> dict[str, Any]:
    """Run the demo; returns the printed result as a dict (errors in km: the example drifter's
    and the medians over all ``drifters``)."""
    if drifters < 1:
        raise ValueError(f"drifters must be >= 1, got {drifters}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    _say(f"1/4 building the model of {sample_path().name} (surface, dt {SAMPLE_DT_S / 3600:g} h)")
    model = build_model(
        sample_path(), out=out / "model", depth=SAMPLE_DEPTH_M, dt=SAMPLE_DT_S, log=lambda m: _say("    " + m)
    )
    summary = model.groups.summary()
    regions_png = plot_regions(
        model.chain.grid,
        model.groups,
        out / "regions.png",
        title="WCOFS surface: flow regions (dt 12 h)",
        metastable=model.metastable,
    )
    sizes = ", ".join(str(a["cells"]) for a in summary["attractors"])
    _say(
        f"    {len(summary['attractors'])} attractors{f' ({sizes} cells)' if sizes else ''}, "
        f"transient groups {', '.join(t['label'] + '=' + str(t['cells']) for t in summary['transient_groups'])}"
    )
    _say(
        f"2/4 simulating {drifters} drifters of {steps} steps (RK4, 10 m2/s diffusion) in the forecast field + "
        f"{perturbation:g} m/s error, read by a noisy, biased heading compass"
    )
    model_field = GridField.from_chain(model.chain)
    sims = [_drifter(model, model_field, steps, perturbation, rng, k) for k in range(drifters)]

    _say("3/4 localizing every drifter: HMM, HMM + surfacing fix, dead reckoning (and corrected to the fix), particle filter")
    errors: dict[str, list[Any]] = {m: [] for m in DEMO_METHODS}
    first: dict[str, Any] = {}
    hmm = CompassHMM(model.chain)  # its structures built once for all the drifters
    for k, (truth, log) in enumerate(sims):
        track = localize(hmm, log.model_copy(update={"end": None}), groups=model.groups, metastable=model.metastable)
        track_end = localize(hmm, log, groups=model.groups)  # end mode "fix": the track ends at the fix
        dr = dead_reckoning(model_field, log, dt=model.chain.dt)
        est = {
            "hmm": track,
            "hmm_end_fix": track_end,
            "dead_reckoning": dr,
            "dead_reckoning_end_fix": end_corrected(model_field, dr, log),
            "particle_filter": particle_filter(model.chain, log, rng, field=model_field, n_particles=particles),
        }
        for m, e in est.items():
            errors[m].append(track_errors(truth.lon, truth.lat, e.lon, e.lat))
        if k == 0:
            first = {"truth": truth, "log": log, **est}

    _say("4/4 writing the example drifter (the first) and the maps")
    truth, log, track, track_end = first["truth"], first["log"], first["hmm"], first["hmm_end_fix"]
    (out / "log.json").write_text(log.model_dump_json(indent=2))
    (out / "track.geojson").write_text(json.dumps(track.to_geojson(), indent=1))
    (out / "track_endfix.geojson").write_text(json.dumps(track_end.to_geojson(), indent=1))
    (out / "truth.geojson").write_text(json.dumps(_line(truth.lon, truth.lat, "true track")))
    track_png = plot_regions(
        model.chain.grid,
        model.groups,
        out / "track.png",
        title=f"Simulated drifter, {steps} x 12 h: truth vs estimates",
        tracks=[
            ("truth", truth.lon, truth.lat),
            ("HMM (start fix only)", track.lon, track.lat),
            ("HMM + surfacing fix", track_end.lon, track_end.lat),
            ("dead reckoning", first["dead_reckoning"].lon, first["dead_reckoning"].lat),
        ],
        zoom_pad_km=15.0,
    )

    def row(e: TrackErrors) -> dict[str, float]:
        return {"final_km": round(e.final_km, 2), "summed_km": round(e.summed_km, 1), "mean_km": round(e.mean_km, 2)}

    medians = {
        m: {
            "final_km": round(float(np.median([e.final_km for e in es])), 2),
            "mean_km": round(float(np.median([e.mean_km for e in es])), 2),
        }
        for m, es in errors.items()
    }
    regions = track.regions
    left_at = None if track.outside is None else track.outside.left_at
    result = {
        "model": str(model.path),
        "attractors": [a["cells"] for a in summary["attractors"]],
        "transient_groups": [t["label"] for t in summary["transient_groups"]],
        "steps": steps,
        "drifters": drifters,
        "final_region": None if regions is None else regions.final,
        "absorption": {}
        if regions is None or regions.absorption is None
        else {a: round(float(p), 3) for a, p in zip(regions.attractors, regions.absorption, strict=True)},
        "credible_area_km2_last": round(float(track.credible.area_km2[-1]), 1),
        "metastable": _metastable_at(model, track),
        "outside": {
            "left_domain_at": None if left_at is None else iso(left_at),
            "outside_probability": round(0.0 if track.outside is None else track.outside.probability, 4),
        },
        "errors_km": {m: row(es[0]) for m, es in errors.items()},
        "median_errors_km": medians,
        "files": {
            "regions": str(regions_png),
            "track_map": str(track_png),
            "track": str(out / "track.geojson"),
            "log": str(out / "log.json"),
        },
    }
    return result


def _metastable_at(model: Model, track: Track) -> dict[str, Any]:
    """The metastable region of the track's last point (``track.metastable``: the region of the
    last Viterbi cell, each region's probability under the final posterior, the 7-day exit
    chance), with the region's figures; ``{"region": "outside"}`` when the track left the domain
    (it is in no region)."""
    assert model.metastable is not None  # build_model always computes them
    at = track.metastable
    if at is None:  # the most likely path left the domain: no region
        return {"region": "outside", "exit_7d": 1.0}
    out: dict[str, Any] = {"region": "transition zone", "k": model.metastable.k, "exit_7d": round(at.exit_7d, 4)}
    if at.region is not None:
        r = model.metastable.regions[at.region - 1]
        out.update(
            region=f"M{at.region}",
            probability=round(at.probabilities[at.region], 3),
            retention=round(r.retention, 3),
            residence=r.residence_text(),
            drains=r.outside,
        )
    return out


def _region_text(ms: dict[str, Any]) -> str:
    """One line for people from :func:`_metastable_at`'s dict."""
    if ms["region"] == "outside":
        return "none, the track left the domain"
    text = ms["region"] + (f" of {ms['k']}" if "k" in ms else "")
    if "retention" in ms:
        drains = ", drains out of the domain" if ms["drains"] else ""
        text += (
            f" (P {ms['probability']:.0%} under the final posterior; the region keeps {ms['retention']:.1%} per step,"
            f" residence {ms['residence']}{drains})"
        )
    return text + f"; leaves the domain within 7 days with probability {ms['exit_7d']:.1%}"


def cmd_demo(args: argparse.Namespace) -> int:
    res = run_demo(
        args.out, steps=args.steps, seed=args.seed, perturbation=args.perturbation, drifters=args.drifters
    )
    print(f"model: {res['model']}  attractors {res['attractors']}  groups {res['transient_groups']}")
    absorption = res["absorption"] or "none (no attractor: with open edges every cell eventually leaves)"
    print(
        f"example drifter: {res['steps']} readings, ends in region {res['final_region']}, absorption {absorption},"
        f" 90% region {res['credible_area_km2_last']} km2"
    )
    edge = res["outside"]
    where = f"left the domain at {edge['left_domain_at']}" if edge["left_domain_at"] else "stays in the domain"
    print(f"open edges: the most likely path {where}; P(outside at the end) {edge['outside_probability']:.1%}")
    print("metastable region at the last point: " + _region_text(res["metastable"]))
    print(f"{'method':<24}{'final km':>10}{'summed km':>12}{'mean km':>10}")
    for name, e in res["errors_km"].items():
        print(f"{name:<24}{e['final_km']:>10.2f}{e['summed_km']:>12.1f}{e['mean_km']:>10.2f}")
    print(f"medians over {res['drifters']} drifters:")
    print(f"{'method':<24}{'final km':>10}{'mean km':>10}")
    for name, e in res["median_errors_km"].items():
        print(f"{name:<24}{e['final_km']:>10.2f}{e['mean_km']:>10.2f}")
    print("(the end-fix rows use the surfacing fix; compare them with each other, not with the others)")
    print("files: " + ", ".join(f"{k}={v}" for k, v in res["files"].items()))
    return 0


def add_cli(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``driftloc demo``."""
    p = sub.add_parser(
        "demo", help="build the shipped sample's model, simulate and localize a drifter, print errors, write plots"
    )
    p.add_argument("--out", default="demo-output", help="output directory (default demo-output)")
    p.add_argument("--steps", type=int, default=40, help="compass readings in the simulated log (default 40 = 20 days)")
    p.add_argument("--seed", type=int, default=7, help="random seed (default 7)")
    p.add_argument(
        "--perturbation", type=float, default=0.05, help="forecast error of the simulated ocean, m/s rms (default 0.05)"
    )
    p.add_argument("--drifters", type=int, default=5, help="simulated drifters behind the medians (default 5)")
    p.set_defaults(func=cmd_demo)
