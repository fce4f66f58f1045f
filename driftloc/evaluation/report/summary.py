"""``summary.md``: the report's markdown tables (and image links to its figures)."""

from __future__ import annotations

from driftloc.evaluation.report.cells import final_summed, paired_median
from driftloc.evaluation.report.format import fmt, pct, slug, stats_row, table
from driftloc.evaluation.report.selection import (
    START_VARIANTS,
    all_methods,
    baselines,
    end_fix_baselines,
    final_competitors,
    present,
)
from driftloc.evaluation.results import EvaluationReport
from driftloc.evaluation.stats import median

_DISTRIBUTION = ["n", "mean", "p10", "p25", "median", "p75", "p90"]


def summary_markdown(rep: EvaluationReport, image_dir: str | None = None) -> str:
    """The markdown summary (tables; image links when ``image_dir`` is given)."""
    out = ["# driftloc evaluation report", ""]
    out += _header(rep)
    out += diagnostics(rep)
    out += _headline(rep)
    out += _baselines(rep)
    out += _lengths(rep, image_dir)
    out += _regions(rep, image_dir)
    out += _starts(rep, image_dir)
    if image_dir is not None and rep.examples:
        out += ["## Example tracks", ""]
        out += [f"![example, {ex.setting}]({image_dir}/example_{slug(ex.setting)}.png)" for ex in rep.examples]
        out.append("")
    return "\n".join(out)


def _header(rep: EvaluationReport) -> list[str]:
    cfg, info = rep.config, rep.model_info
    g = info["groups"]
    att = ", ".join(f"{a['label']} {a['cells']}" for a in g["attractors"])
    tgs = ", ".join(f"{t['label']} {t['cells']}" for t in g["transient_groups"])
    step_km = info["median_speed_ms"] * info["dt_s"] / 1000
    out = [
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
    details = info.get("truth_details", {})
    for s in rep.settings():
        extra = f" ({details[s]})" if details.get(s) else ""
        out.append(f"- `{s}`: {rep.description(s)}{extra}")
    out.append("")
    return out


def diagnostics(rep: EvaluationReport) -> list[str]:
    """Per-setting facts about the simulated truths (experiment 1): how far they went, how often
    they moved where the chain cannot, where they ended."""
    rows = []
    for s in rep.settings():
        f = rep.truth_facts(s)
        if f is None:
            continue
        rows.append(
            [
                f"`{s}`",
                str(f.drifters),
                fmt(f.median_travel_km),
                pct(f.off_support),
                pct(f.at_wall),
                pct(f.in_attractor),
            ]
        )
    if not rows:
        return []
    header = ["setting", "drifters", "median displacement km", "moves off the chain", "end at wall/edge"]
    return [
        "Simulated truths of experiment 1 (all lengths): median start-to-end displacement, share of "
        "true cell moves with zero probability in the chain (the HMM cannot make them and must explain "
        "them as compass errors), share ending on a wall or grid-edge cell, share ending in an attractor.",
        "",
        table([*header, "end in attractor"], rows),
        "",
    ]


def _headline(rep: EvaluationReport) -> list[str]:
    lengths = rep.configs("length")
    if not lengths or "dead_reckoning" not in rep.config.methods:
        return []
    out = ["## Headline: HMM vs dead reckoning, final-location error by log length", ""]
    rows = []
    for s in rep.settings():
        cells = []
        for c in lengths:
            cmp = rep.comparison(s, "dead_reckoning", config=c)
            cells.append(f"{fmt(cmp.median_a)} / {fmt(cmp.median_b)} ({pct(cmp.win_rate)})")
        rows.append([f"`{s}`", *cells, "**yes**" if rep.hmm_beats_dead_reckoning(s) else "no"])
    out += [
        "Median final error, HMM / dead reckoning (km), with the share of drifters where the HMM is closer; "
        "last column: is the HMM's median lower at every length?",
        "",
        table(["setting", *[f"{c} steps" for c in lengths], "HMM lower at every length"], rows),
        "",
    ]
    rows = []
    for s in rep.settings():
        cells = []
        for c in lengths:
            d = rep.errors(s, "length", c, "hmm", "final_km") - rep.errors(s, "length", c, "dead_reckoning", "final_km")
            cells.append(paired_median(d))
        rows.append([f"`{s}`", *cells])
    out += [
        "Paired median of (HMM − dead reckoning) final error, km, with a 90 % bootstrap interval "
        "(2000 resamples of the drifters, fixed seed): negative = HMM closer.",
        "",
        table(["setting", *[f"{c} steps" for c in lengths]], rows),
        "",
    ]
    return out


def _baselines(rep: EvaluationReport) -> list[str]:
    if not rep.configs("length"):
        return []
    out = ["## How much the HMM beats each baseline (experiment 1, all lengths pooled)", ""]
    out += [
        "Paired over the same drifters: medians, reduction = 1 − median(HMM)/median(baseline), "
        "wins = share of drifters where the HMM's error is smaller (ties count half).",
        "",
    ]
    rows = []

    def row(s: str, method: str, base: str, metric: str) -> list[str]:
        cmp = rep.comparison(s, base, metric=metric, method=method)
        return [
            f"`{s}`",
            rep.label(method),
            rep.label(base),
            metric.removesuffix("_km"),
            fmt(cmp.median_a),
            fmt(cmp.median_b),
            pct(cmp.reduction),
            pct(cmp.win_rate),
        ]

    for s in rep.settings():
        rows += [row(s, "hmm", base, metric) for base in baselines(rep) for metric in ("final_km", "summed_km")]
        rows += [row(s, "hmm_end", base, "mean_km") for base in end_fix_baselines(rep)]
    header = ["setting", "method", "baseline", "error", "method median", "baseline median", "reduction"]
    out += [table([*header, "method wins"], rows), ""]
    return out


def _lengths(rep: EvaluationReport, image_dir: str | None) -> list[str]:
    lengths = rep.configs("length")
    if not lengths:
        return []
    have = all_methods(rep)
    out = ["## Experiment 1: error vs log length", ""]
    for s in rep.settings():
        out += [f"### `{s}`", ""]
        if image_dir is not None:
            out += [f"![error vs length, {s}]({image_dir}/length_{slug(s)}.png)", ""]
            if "hmm_end" in have:
                out += [f"![with the end fix, {s}]({image_dir}/endfix_{slug(s)}.png)", ""]
        for metric in ("final_km", "summed_km", "mean_km"):
            rows = [
                [rep.label(m)] + [fmt(median(rep.errors(s, "length", c, m, metric))) for c in lengths] for m in have
            ]
            out += [
                f"Median {metric.removesuffix('_km')} error (km):",
                "",
                table(["method", *[f"{c} steps" for c in lengths]], rows),
                "",
            ]
        rows = [
            [c, rep.label(m), *stats_row(rep.errors(s, "length", c, m, "final_km"))]
            for c in lengths
            for m in final_competitors(rep)
        ]
        out += ["Final error distribution (km):", "", table(["steps", "method", *_DISTRIBUTION], rows), ""]
    return out


def _regions(rep: EvaluationReport, image_dir: str | None) -> list[str]:
    cfg = rep.config
    regions = rep.configs("region")
    if not regions:
        return []
    out = [f"## Experiment 2: by start region ({cfg.region_steps} steps, {cfg.region_runs} drifters each)", ""]
    if rep.skipped_regions:
        out += [
            f"Left out (fewer than {cfg.min_region_cells} cells, or beyond {cfg.max_regions} regions): "
            f"{', '.join(rep.skipped_regions)}.",
            "",
        ]
    fair = final_competitors(rep)
    for s in rep.settings():
        out += [f"### `{s}`", ""]
        if image_dir is not None:
            out += [f"![error by region, {s}]({image_dir}/region_{slug(s)}.png)", ""]
        rows = [[c, *[final_summed(rep, s, "region", c, m) for m in fair]] for c in regions]
        out += ["Median final / summed error (km):", "", table(["region", *[rep.label(m) for m in fair]], rows), ""]
    return out


def _starts(rep: EvaluationReport, image_dir: str | None) -> list[str]:
    cfg = rep.config
    if not rep.configs("start"):
        return []
    out = [
        "## Experiment 3: deterministic vs neighbourhood start "
        f"({cfg.start_steps} steps, {cfg.start_runs} drifters, ring {cfg.ring})",
        "",
    ]
    rows = []
    for s in rep.settings():
        for m in present(rep, START_VARIANTS):
            v = rep.errors(s, "start", "start", m, "final_km")
            sm = rep.errors(s, "start", "start", m, "summed_km")
            rows.append([f"`{s}`", rep.label(m), *stats_row(v), fmt(median(sm), 0)])
    out += [
        "Final error (km) and median summed error (km):",
        "",
        table(["setting", "start", *_DISTRIBUTION, "median summed"], rows),
        "",
    ]
    if image_dir is not None:
        out += [f"![deterministic vs neighbourhood, {s}]({image_dir}/start_{slug(s)}.png)" for s in rep.settings()]
        out.append("")
    return out
