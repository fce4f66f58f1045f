"""Benchmark: model build + long-term analysis at scale, and the dense transitive-closure baseline.

Usage: ``python bench/build.py [--quick]``

Prints a table, then as its LAST line one JSON object::

    {"sizes": [{"cells", "build_s", "analysis_s", "peak_mib", "attractors", ...}, ...],
     "ratio_vs_closure": <closure seconds / our analysis seconds at N = 2,500>, ...}

Each size runs in a fresh subprocess so ``peak_mib`` is that run's own peak resident memory
(``ru_maxrss``), not the high-water mark of an earlier, larger size. The field is
:func:`driftloc.fields.multi_sinks` (a lattice of sinks every 50 cells: hundreds of attractors,
domains and boundary regions at 10^6 cells), built with the default rule (3 x 3 sampling, r 0.8)
at dt = 12 h. The baseline is what the paper's Algorithm 1 implies: the transitive closure of the
cell graph by repeated squaring of the dense boolean reachability matrix (float32 BLAS products,
the fastest dense formulation available here), then persistent groups and domiciles read off it.
Targets on a 2-core machine: 10^6 cells built and analysed (absorption included) in < 30 s and
< 3 GiB; ratio >= 1000.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time

import numpy as np

DT = 43200.0


def _cpu() -> float:
    """CPU seconds (user + system) of this process: what a run costs, whatever else the shared
    machine is doing (wall time on a loaded 2-core machine can be twice the CPU time)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def one_size(side: int) -> dict[str, float]:
    """Build and analyse a ``side x side`` multi-sink model in this process."""
    from driftloc import fields
    from driftloc.analysis import analyze
    from driftloc.cellmap import build_chain

    layer = fields.multi_sinks(side, side, spacing=50)
    c0, t0 = _cpu(), time.perf_counter()
    chain = build_chain(layer, dt=DT, littoral=0)
    c1, t1 = _cpu(), time.perf_counter()
    groups = analyze(chain.P[0], absorption=True)
    c2, t2 = _cpu(), time.perf_counter()
    return {
        "cells": chain.n,
        "build_s": round(t1 - t0, 3),
        "analysis_s": round(t2 - t1, 3),
        "build_cpu_s": round(c1 - c0, 3),
        "analysis_cpu_s": round(c2 - c1, 3),
        "peak_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "nnz": int(chain.P[0].nnz),
        "attractors": groups.n_attractors,
        "transient_groups": len(groups.transient_groups),
    }


def dense_closure_classes(P) -> tuple[int, float]:
    """The paper's way: dense transitive closure, then closed classes. Returns (g, seconds)."""
    t0 = time.perf_counter()
    n = P.shape[0]
    R = (P.toarray() > 0).astype(np.float32)
    np.fill_diagonal(R, 1.0)
    for _ in range(int(math.ceil(math.log2(max(n, 2)))) + 1):
        R2 = ((R @ R) > 0).astype(np.float32)
        if np.array_equal(R2, R):
            break
        R = R2
    reach = R > 0
    mutual = reach & reach.T
    persistent = np.all(~reach | mutual, axis=1)  # everything i reaches, reaches i back
    # attractor id = smallest member; domiciles = attractors reachable
    rep = np.where(persistent, np.argmax(mutual, axis=1), -1)
    attractors = np.unique(rep[persistent])
    _ = reach[:, attractors]  # domicile sets of every cell
    return int(attractors.size), time.perf_counter() - t0


def closure_ratio(side: int = 50, repeats: int = 5) -> dict[str, float]:
    from driftloc import fields
    from driftloc.analysis import analyze
    from driftloc.cellmap import build_chain

    layer = fields.multi_sinks(side, side, spacing=25)
    chain = build_chain(layer, dt=DT, littoral=0)
    P = chain.P[0]
    analyze(P)  # warm numba caches
    ours = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        g = analyze(P, absorption=False)
        ours.append(time.perf_counter() - t0)
    ours_abs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        analyze(P, absorption=True)
        ours_abs.append(time.perf_counter() - t0)
    g_dense, dense_s = dense_closure_classes(P)
    if g_dense != g.n_attractors:
        raise SystemExit(f"closure baseline found {g_dense} attractors, ours {g.n_attractors}")
    best = min(ours)
    return {
        "closure_cells": chain.n,
        "closure_s": round(dense_s, 4),
        "ours_s": round(best, 6),
        "ours_with_absorption_s": round(min(ours_abs), 6),
        "ratio_vs_closure": round(dense_s / best, 1),
        "ratio_vs_closure_with_absorption": round(dense_s / min(ours_abs), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="10^4 and 10^5 cells only (< 60 s)")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one_size(args.one)))
        return
    sides = [100, 316] if args.quick else [100, 316, 1000]
    # warm numba's on-disk cache so the first size does not pay compilation
    subprocess.run([sys.executable, __file__, "--one", "60"], check=True, capture_output=True)
    sizes = []
    for side in sides:
        out = subprocess.run([sys.executable, __file__, "--one", str(side)], check=True, capture_output=True, text=True)
        sizes.append(json.loads(out.stdout.strip().splitlines()[-1]))
    ratio = closure_ratio()
    print(
        f"{'cells':>10} {'build s':>9} {'(cpu s)':>8} {'analysis s':>11} {'(cpu s)':>8} {'peak MiB':>9} {'attractors':>11}"
    )
    for s in sizes:
        print(
            f"{s['cells']:>10} {s['build_s']:>9.2f} {s['build_cpu_s']:>8.2f} {s['analysis_s']:>11.2f}"
            f" {s['analysis_cpu_s']:>8.2f} {s['peak_mib']:>9.0f} {s['attractors']:>11}"
        )
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: wall times grow with it, CPU times do not")
    print(
        f"dense transitive closure at N = {ratio['closure_cells']}: {ratio['closure_s']:.2f} s; ours "
        f"{ratio['ours_s'] * 1e3:.2f} ms (classes + domiciles), {ratio['ours_with_absorption_s'] * 1e3:.2f} ms with absorption"
    )
    print(
        f"ratio vs closure: {ratio['ratio_vs_closure']:.0f}x ({ratio['ratio_vs_closure_with_absorption']:.0f}x including absorption)"
    )
    print(
        json.dumps(
            {
                "sizes": sizes,
                **ratio,
                "rule": "sampling k=3 r=0.8",
                "integrator": "rk4",
                "dt_s": DT,
                "load_avg": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
