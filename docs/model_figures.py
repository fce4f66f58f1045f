"""Figures of docs/model.md on forecast time, validity and open boundaries.

Run from the repository root (a few seconds on the shipped sample and small synthetic fields)::

    python docs/model_figures.py            # docs/img/forecast_time.png, validity.png, open_edges.png,
                                            # wcofs_regions*.png, wcofs_metastable.png; prints the
                                            # tables of docs/model.md

Every number drawn is computed here by driftloc itself; nothing is typed in. The table of what
each cell-mapping choice finds on the sample (closed and open edges) is printed as Markdown.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from driftloc import timeline  # noqa: E402
from driftloc.analysis import Groups, analyze, metastable_regions  # noqa: E402
from driftloc.analysis.spectral import implied_timescales  # noqa: E402
from driftloc.cellmap import Chain, build_chain  # noqa: E402
from driftloc.fields import regular_layer  # noqa: E402
from driftloc.hmm import LocalizeOptions, localize  # noqa: E402
from driftloc.log import CompassLog  # noqa: E402
from driftloc.plot import plot_regions  # noqa: E402
from driftloc.roms import read_layer  # noqa: E402
from driftloc.sample import sample_path  # noqa: E402

IMG = Path(__file__).resolve().parent / "img"
T0 = np.datetime64("2024-01-01T00:00:00", "s")
DT = 43200.0


def east_then_west_with_tide(hours: int = 48, ny: int = 7, nx: int = 121):
    """Hourly records: a residual of 2 cells per 12 h east for a day, then west, plus a 12.42 h
    tide of 0.3 m/s (1 km cells)."""
    t = np.arange(hours + 1, dtype=np.float64)
    residual = np.sign(24.0 - t) * 2000.0 / DT
    tide = 0.3 * np.cos(2 * np.pi * t / 12.42)
    u = (residual + tide)[:, None, None] * np.ones((hours + 1, ny, nx))
    layer = regular_layer(u, np.zeros_like(u), 1000.0, times=T0 + (t * 3600).astype("timedelta64[s]"))
    return layer, t, residual + tide


def one_record_per_step(layer, steps: Chain) -> Chain:
    """The chain of the old indexing: step k used record k, frozen over the whole step."""
    n = len(steps.P)
    frozen = [build_chain(layer.select_record(k), dt=DT, littoral=0) for k in range(n)]
    return replace(
        frozen[0],
        P=tuple(c.P[0] for c in frozen),
        exit=tuple(c.exit[0] for c in frozen),
        u=np.concatenate([c.u for c in frozen]),
        v=np.concatenate([c.v for c in frozen]),
        times=steps.times,
        valid_until=steps.valid_until,
    )


def log_likelihood(chain: Chain, compass: str) -> float:
    c = int(chain.grid.id_map[3, 60])
    log = CompassLog(
        log_id="fig",
        depth_m=0.0,
        start_time=datetime(2024, 1, 1, tzinfo=UTC),
        interval_s=DT,
        start={"lon": float(chain.grid.lon[c]), "lat": float(chain.grid.lat[c])},
        compass=compass,
    )
    return localize(chain, log, LocalizeOptions(end="ignore")).log_likelihood


def forecast_time_figure(path: Path) -> None:
    layer, hours, u = east_then_west_with_tide()
    steps = build_chain(layer, dt=DT, time_varying=True, littoral=0)
    old = one_record_per_step(layer, steps)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [2.2, 1]})
    for k, s in enumerate(steps.times):
        h0 = (s - T0).astype(np.int64) / 3600
        ax.axvspan(h0, h0 + DT / 3600, color=("#eef3fb" if k % 2 == 0 else "#f8f8f8"))
        ax.hlines(
            steps.u[k][0], h0, h0 + DT / 3600, color="tab:blue", lw=3, label="step mean (new)" if k == 0 else None
        )
        ax.text(h0 + DT / 7200, 0.42, f"step {k}", ha="center", fontsize=9)
    ax.plot(hours, u, "o", ms=3, color="0.3", label="hourly records")
    ax.plot(
        hours[: len(steps.P)], u[: len(steps.P)], "x", ms=10, mew=2, color="tab:red", label="old: record k at step k"
    )
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set_xlabel("hours from the first record")
    ax.set_ylabel("east velocity (m/s)")
    ax.set_title("a 12 h step integrates the records inside it (interpolated in time)")
    ax.set_ylim(-0.5, 0.5)
    ax.legend(loc="lower left", fontsize=8)
    logs = ("E E W W", "E E E E")
    new = [log_likelihood(steps, c) for c in logs]
    was = [log_likelihood(old, c) for c in logs]
    x = np.arange(len(logs))
    bx.bar(x - 0.2, new, 0.4, color="tab:blue", label="one matrix per 12 h step")
    bx.bar(x + 0.2, was, 0.4, color="tab:red", label="one matrix per record (old)")
    bx.set_xticks(x, [f"log {c}" for c in logs])
    bx.set_ylabel("log-likelihood of the readings")
    bx.set_title("east for a day, then west")
    bx.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(
        f"{path}: log-likelihoods steps {dict(zip(logs, np.round(new, 2), strict=True))}, old {dict(zip(logs, np.round(was, 2), strict=True))}"
    )


def validity_figure(path: Path) -> None:
    covers = (T0, T0 + np.timedelta64(2 * 86400, "s"))
    start = datetime(2024, 1, 1, 6, tzinfo=UTC)
    n = 6
    v = timeline.check_validity(covers, start, n, DT)
    fig, ax = plt.subplots(figsize=(10, 2.6))
    ax.barh(1, 48, left=0, height=0.5, color="tab:blue", alpha=0.35)
    ax.text(24, 1, f"model covers {v.covers[0]} .. {v.covers[1]}", ha="center", va="center", fontsize=9)
    held = np.datetime64(v.held_from.rstrip("Z"), "s") if v.held_from else None
    steps = T0 + np.arange(4) * np.timedelta64(int(DT), "s")  # a time-varying model's 4 steps
    for t in range(n):
        s = np.datetime64(start.replace(tzinfo=None), "s") + np.timedelta64(int(t * DT), "s")
        h0 = (s - T0).astype(np.int64) / 3600
        late = held is not None and s >= held
        k = int(timeline.nearest_step(steps, s))
        ax.barh(0, 12, left=h0, height=0.5, color="tab:orange" if late else "tab:green", edgecolor="white")
        ax.text(h0 + 6, 0, f"P_{k} held" if late else f"P_{k}", ha="center", va="center", fontsize=8)
    ax.set_yticks([0, 1], ["log steps", "model"])
    ax.set_xlabel("hours")
    ax.set_xlim(-2, 80)
    ax.set_title(f"hold (default): {v.warning}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"{path}: {v.to_dict()}")


#: (integrator, rule, dt hours, r) of the table in docs/model.md
CONFIGS = (
    ("rk4", "neighbors", 12, 0.8),
    ("euler", "image", 12, 0.8),
    ("euler", "sampling", 12, 0.8),
    ("euler", "sampling", 24, 0.8),
    ("euler", "sampling", 12, 1.0),
    ("rk4", "sampling", 6, 0.8),
    ("rk4", "sampling", 12, 0.8),
    ("rk4", "sampling", 24, 0.8),
    ("rk4", "image", 12, 0.8),
    ("rk4", "image", 24, 0.8),
    ("rk4", "sampling", 12, 1.0),
)


def _sample_chain(integrator: str, rule: str, hours: float, r: float, edges: str) -> tuple[Chain, Groups]:
    layer = read_layer(sample_path()).select_record(0)
    chain = build_chain(layer, dt=hours * 3600.0, rule=rule, integrator=integrator, r=r, edges=edges)
    return chain, analyze(chain.P[0], exit=chain.exit_probability(0))


def _groups_cell(groups: Groups, most: int = 3) -> str:
    tg = sorted(groups.transient_groups, key=lambda t: -t.cells)
    text = ", ".join(f"{t.label}={t.cells}" for t in tg[:most])
    return text + (f" (+{len(tg) - most} groups)" if len(tg) > most else "") if tg else "none"


def regions_table() -> str:
    """Markdown rows: each configuration on the sample, closed and open edges."""
    rows = [
        "| integrator | rule | dt (h) | r | edges | attractors (sizes) | transient groups (largest) | leave (cells, median steps) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for integrator, rule, hours, r in CONFIGS:
        for edges in ("closed", "open"):
            _, g = _sample_chain(integrator, rule, hours, r, edges)
            sizes = ", ".join(str(int(a)) for a in g.attractor_sizes[:4]) + (" ..." if g.n_attractors > 4 else "")
            lv = g.leaving_summary()
            leave = (
                "-"
                if not lv["cells_that_can_leave"]
                else f"{lv['cells_that_can_leave']}, "
                + ("nan" if lv["median_exit_steps"] is None else f"{lv['median_exit_steps']:.3g}")
            )
            default = integrator == "rk4" and rule == "sampling" and hours == 12 and r == 0.8 and edges == "open"
            cells = [
                integrator,
                rule,
                f"{hours:g}",
                f"{r:g}",
                edges,
                f"{g.n_attractors} ({sizes or '-'})",
                _groups_cell(g),
                leave,
            ]
            rows.append("| " + " | ".join(f"**{c}**" if default else c for c in cells) + " |")
    return "\n".join(rows)


def open_edges_figure(path: Path) -> None:
    """The default sample model: where water leaves in one 12 h step, and when it leaves."""
    chain, g = _sample_chain("rk4", "sampling", 12, 0.8, "open")
    lon, lat = chain.grid.full_lonlat()
    fig, axes = plt.subplots(1, 2, figsize=(11, 6.5))
    step = chain.grid.to_grid(chain.exit_probability(0))
    m = axes[0].pcolormesh(
        lon, lat, np.ma.masked_invalid(np.where(step > 0, step, np.nan)), cmap="viridis", shading="nearest"
    )
    axes[0].set_title("probability of leaving during one 12 h step")
    fig.colorbar(m, ax=axes[0], shrink=0.7)
    days = chain.grid.to_grid(g.exit_time * chain.dt / 86400.0)
    m = axes[1].pcolormesh(
        lon,
        lat,
        np.log10(np.clip(days, 0.1, None)),
        cmap="magma_r",
        shading="nearest",
        vmin=-1,
        vmax=float(np.nanmax(np.log10(days))),
    )
    axes[1].set_title("expected time until leaving, log10 days\n(given it leaves; every cell leaves)")
    fig.colorbar(m, ax=axes[1], shrink=0.7)
    for ax in axes:
        land = np.isnan(chain.grid.to_grid(np.zeros(chain.n)))
        ax.contourf(lon, lat, land, levels=[0.5, 1.5], colors=["#dccca8"])
        ax.set_aspect(1.0 / np.cos(np.deg2rad(np.mean(chain.grid.lat))))
        ax.set_xlabel("longitude (degrees east)")
    axes[0].set_ylabel("latitude (degrees north)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    lv = g.leaving_summary()
    print(f"{path}: {int((chain.exit_probability(0) > 0).sum())} cells leak per step; {lv}")


def region_maps() -> None:
    """The three region maps of docs/model.md (open edges, record 2024-10-17 01:00)."""
    for name, (integrator, rule, hours) in {
        "wcofs_regions.png": ("rk4", "sampling", 12),
        "wcofs_regions_euler.png": ("euler", "sampling", 12),
        "wcofs_regions_rk4_24h.png": ("rk4", "image", 24),
    }.items():
        chain, g = _sample_chain(integrator, rule, hours, 0.8, "open")
        title = f"sample, {integrator} {rule}, {hours} h, open edges: {g.n_attractors} attractors"
        plot_regions(chain.grid, g, IMG / name, title=title)
        print(f"{IMG / name}: {g.summary()['attractors']}, {_groups_cell(g)}")


def _region_row(r) -> str:  # noqa: ANN001 - driftloc.analysis.Region
    e = r.exit_probability
    return (
        f"| M{r.id}{' (outside)' if r.outside else ''} | {r.cells} | {r.area_km2:,.0f} | {r.retention:.1%} |"
        f" {r.retention_day:.1%} | {r.retention_occupation:.1%} | {r.residence_text()} |"
        f" {e['1d']:.1%} / {e['7d']:.1%} / {e['30d']:.1%} |"
    )


def metastable_figure(path: Path) -> None:
    """The default sample model's attractor map beside its metastable regions (what `driftloc
    analyze MODEL --plot` draws), the regions' table and the regions for each given k."""
    chain, g = _sample_chain("rk4", "sampling", 12, 0.8, "open")
    ms = metastable_regions(chain, attractor=g.attractor)
    plot_regions(chain.grid, g, path, title="default model (rk4, 12 h, open edges): the paper's classes", metastable=ms)
    info = ms.info()
    t = implied_timescales(ms.values)
    print(f"{path}: k = {ms.k} ({ms.k_rule}), {info['transition_cells']} transition cells, solver {ms.solver}")
    print("eigenvalues " + ", ".join(f"{v:.5f}" for v in ms.values))
    print("time scales t_j (steps) " + ", ".join(f"{x:.1f}" for x in t[1:]))
    print("gap ratios t_k / t_k+1, k = 2.. " + ", ".join(f"{a / b:.2f}" for a, b in zip(t[1:-1], t[2:], strict=True)))
    print(
        "| region | cells | km² | stays per step | per day | per step, by occupation | residence | leaves in 1 / 7 / 30 d |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in ms.regions:
        print(_region_row(r))
    print("| k | transition cells | regions: cells, stays per step (* holds the outside state) | > 0.9 per step |")
    print("|---|---|---|---|")
    for k in range(2, 8):
        mk = ms if k == ms.k else metastable_regions(chain, k=k, attractor=g.attractor)
        regs = ", ".join(f"M{r.id}{'*' if r.outside else ''} {r.cells} {r.retention:.3f}" for r in mk.regions)
        held = sum(r.retention > 0.9 for r in mk.regions)
        print(f"| {k}{' (gap)' if k == ms.k else ''} | {int((mk.label < 0).sum())} | {regs} | {held} |")


def main(argv: list[str]) -> int:
    IMG.mkdir(exist_ok=True)
    forecast_time_figure(IMG / "forecast_time.png")
    validity_figure(IMG / "validity.png")
    open_edges_figure(IMG / "open_edges.png")
    region_maps()
    metastable_figure(IMG / "wcofs_metastable.png")
    print(regions_table())
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
