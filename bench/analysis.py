"""Benchmark: metastable regions at scale, beside the build and the paper's classification.

Usage: ``python bench/analysis.py [--quick] [--integrator rk4|euler]``

Prints a table, then as its LAST line one JSON object::

    {"sizes": [{"cells", "build_s", "classes_s", "metastable_s", "analysis_s", "peak_mib", "k", ...}, ...], ...}

The field is :func:`driftloc.fields.gyre_lattice` with 2 x 5 gyres (ten almost-invariant sets
separated by separatrices that only the chain's noise crosses), 1 km cells, built with the
default rule (3 x 3 sampling, r 0.8, RK4 flow map) at dt = 12 h; the metastable regions are asked
for with k = 10 (the issue's target) and the benchmark also prints the k the spectral gap would
choose from the same eigenvalues. ``quality`` is the share of each gyre's core (its central half)
that lands in one region, the worst gyre.

Each size runs in two fresh subprocesses: one builds the chain and saves its matrix
(``build_s``, ``build_peak_mib``); the other loads it and analyses it, so ``peak_mib`` is the
analysis' own peak resident memory (``ru_maxrss``) with the chain in memory, and ``classes_s``
(attractors, domains, absorption) and ``metastable_s`` (everything of the metastable regions:
measure, eigenpairs, assignment, retention, residence, exit probabilities) are its wall times;
``analysis_s`` is their sum. Target on this 2-core machine: 10^6 cells, k = 10, metastable
regions in < 60 s and < 3 GiB.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DT = 43200.0
ROWS, COLS = 2, 5


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _peak_mib() -> float:
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


def _layer(ny: int):
    from driftloc import fields

    return fields.gyre_lattice(ny, int(round(ny * COLS / ROWS)), rows=ROWS, cols=COLS, amplitude=0.1)


def build_one(ny: int, integrator: str, out: str) -> dict[str, float]:
    """Build the chain of a ``ny``-row lattice and save its matrix to ``out`` (npz)."""
    import scipy.sparse as sp

    from driftloc.cellmap import build_chain

    layer = _layer(ny)
    c0, t0 = _cpu(), time.perf_counter()
    chain = build_chain(layer, dt=DT, littoral=0, integrator=integrator)
    res = {
        "cells": chain.n,
        "build_s": round(time.perf_counter() - t0, 3),
        "build_cpu_s": round(_cpu() - c0, 3),
        "build_peak_mib": _peak_mib(),
        "nnz": int(chain.P[0].nnz),
    }
    sp.save_npz(out, chain.P[0], compressed=False)
    return res


def analyse_one(ny: int, matrix: str, k: int, integrator: str) -> dict[str, float]:
    """Load the saved matrix and run the classification and the metastable regions on it."""
    import scipy.sparse as sp

    from driftloc.analysis import analyze, metastable_regions
    from driftloc.analysis.spectral import choose_k
    from driftloc.cellmap import Chain, grid_from_layer

    layer = _layer(ny)
    grid = grid_from_layer(layer, littoral=0)
    P = sp.load_npz(matrix).tocsr()
    chain = Chain(
        grid=grid,
        P=(P,),
        u=layer.u[:1].reshape(1, -1)[:, grid.index],
        v=layer.v[:1].reshape(1, -1)[:, grid.index],
        times=layer.times[:1],
        dt=DT,
        r=0.8,
        rule="sampling",
        boundary="flow",
        samples=3,
        depth=0.0,
        integrator=integrator,
        edges="closed",  # the saved matrix without its exits: labelled as before open edges were the default
    )
    c0, t0 = _cpu(), time.perf_counter()
    groups = analyze(P, absorption=True)
    t1, c1 = time.perf_counter(), _cpu()
    ms = metastable_regions(chain, k=k, attractor=groups.attractor)
    t2, c2 = time.perf_counter(), _cpu()
    img = grid.to_grid(ms.label.astype(np.float64), fill=-1)
    ny_, nx_ = grid.shape
    quality = 1.0
    owners = set()
    for i in range(ROWS):
        for j in range(COLS):
            y0, y1 = int(ny_ * (i + 0.25) / ROWS), int(ny_ * (i + 0.75) / ROWS)
            x0, x1 = int(nx_ * (j + 0.25) / COLS), int(nx_ * (j + 0.75) / COLS)
            core = img[y0:y1, x0:x1].ravel()
            vals, counts = np.unique(core, return_counts=True)
            quality = min(quality, float(counts.max() / core.size))
            owners.add(int(vals[np.argmax(counts)]))
    return {
        "classes_s": round(t1 - t0, 3),
        "metastable_s": round(t2 - t1, 3),
        "analysis_s": round(t2 - t0, 3),
        "classes_cpu_s": round(c1 - c0, 3),
        "metastable_cpu_s": round(c2 - c1, 3),
        "peak_mib": _peak_mib(),
        "attractors": groups.n_attractors,
        "k": ms.k,
        "k_by_gap": choose_k(ms.values, len(ms.values) - 1),
        "solver": ms.solver,
        "max_residual": float(ms.residuals[: ms.k].max()),
        "min_retention": round(min(r.retention for r in ms.regions), 6),
        "transition_cells": int((ms.label < 0).sum()),
        "gyres_found": len(owners - {-1}),
        "quality": round(quality, 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="10^4 and 10^5 cells only")
    ap.add_argument("--integrator", default="rk4", choices=["rk4", "euler"], help="flow map of the build (default rk4)")
    ap.add_argument("--k", type=int, default=10, help="number of regions asked for (default 10)")
    ap.add_argument("--build", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--analyse", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.build:
        print(json.dumps(build_one(int(args.build[0]), args.integrator, args.build[1])))
        return
    if args.analyse:
        print(json.dumps(analyse_one(int(args.analyse[0]), args.analyse[1], args.k, args.integrator)))
        return
    rows = [63, 200] if args.quick else [63, 200, 632]  # 10^4, 10^5, 10^6 cells
    sizes = []
    with tempfile.TemporaryDirectory() as tmp:
        for ny in [20] + rows:  # the first, tiny size warms numba's on-disk cache
            mat = str(Path(tmp) / f"P_{ny}.npz")
            base = [sys.executable, __file__, "--integrator", args.integrator, "--k", str(args.k)]
            b = subprocess.run([*base, "--build", str(ny), mat], check=True, capture_output=True, text=True)
            a = subprocess.run([*base, "--analyse", str(ny), mat], check=True, capture_output=True, text=True)
            if ny != 20:
                sizes.append(
                    {**json.loads(b.stdout.strip().splitlines()[-1]), **json.loads(a.stdout.strip().splitlines()[-1])}
                )
    print(
        f"{'cells':>10} {'build s':>8} {'classes s':>9} {'metastable s':>12} {'(cpu s)':>8} {'peak MiB':>9}"
        f" {'k':>3} {'gap k':>5} {'gyres':>5} {'quality':>7} {'min ret':>7} {'residual':>9}  solver"
    )
    for s in sizes:
        print(
            f"{s['cells']:>10} {s['build_s']:>8.1f} {s['classes_s']:>9.2f} {s['metastable_s']:>12.2f}"
            f" {s['metastable_cpu_s']:>8.1f} {s['peak_mib']:>9.0f} {s['k']:>3} {s['k_by_gap']:>5} {s['gyres_found']:>5}"
            f" {s['quality']:>7.3f} {s['min_retention']:>7.4f} {s['max_residual']:>9.1e}  {s['solver']}"
        )
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: wall times grow with it, CPU times do not")
    print(
        json.dumps(
            {
                "sizes": sizes,
                "field": f"gyre_lattice {ROWS}x{COLS}",
                "rule": "sampling k=3 r=0.8",
                "integrator": args.integrator,
                "dt_s": DT,
                "k": args.k,
                "load_avg": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
