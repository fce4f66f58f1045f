"""Benchmark of forward prediction (driftloc.predict): 10 days on the shipped sample, and the
cost per day of horizon on a 10^6-cell chain.

Usage::

    python bench/predict.py           # the sample, and a double-gyre chain of 1000 x 1000 cells
    python bench/predict.py --quick   # the sample, and 316 x 316 cells (about 10^5)

Prints a human-readable table, then, as the LAST stdout line, one JSON object.

What is measured (wall-clock seconds, best of ``--repeat`` runs):

* ``sample_10d_s``: :func:`driftloc.predict.predict` from a fix in the middle of the sample's
  open-edge chain (12 h steps) at each of the 10 days ahead: the propagation, the most likely
  cell, mean, 50 % and 90 % regions with their polygons and the metastable region, as ``driftloc
  predict`` computes them (target: well under a second). ``sample_10d_no_polygons_s`` without
  the outlines.
* ``propagation_overhead``: the propagation alone (:func:`driftloc.predict.propagate`, 20 steps)
  divided by a bare loop of the same sparse products ``p = P.T @ p`` in this process (1.0: no
  overhead beyond the products).
* ``big``: a double-gyre chain (driftloc.fields, ``rule="image"``, 1 km cells, dt = 1 h) with
  a uniform start (every cell alive): ``seconds_per_day`` of propagation (24 steps),
  ``summary_s`` for one time's summaries without polygons (regions sort the alive cells), and
  ``polygon_s`` for the 90 % region's outline.

The machine is shared: the load average before and after is reported with the results.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from datetime import timedelta
from typing import Any

import numpy as np

from driftloc.cellmap import build_chain
from driftloc.fields import double_gyre
from driftloc.model import make_model
from driftloc.predict import fix_start, posterior_start, predict, predict_model, propagate, summarise
from driftloc.predict.summary import with_polygon
from driftloc.roms import read_layer
from driftloc.sample import SAMPLE_DT_S, sample_path


def best_of(fn: Any, repeat: int) -> tuple[float, Any]:
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def sample_case(repeat: int) -> dict[str, Any]:
    chain = build_chain(read_layer(sample_path()), dt=SAMPLE_DT_S, edges="open")
    model = make_model(chain, name="bench", source="WCOFS_subset.nc")
    grid = chain.grid
    i = grid.n // 2
    start = fix_start(chain, float(grid.lat[i]), float(grid.lon[i]), chain.times[0], accuracy_m=2000.0)
    t0 = start.time.astype("datetime64[s]").item()
    days = [t0 + timedelta(days=d) for d in range(1, 11)]
    predict_model(model, start, days)  # warm-up (first outline, numba-free but cached areas)
    full, fc = best_of(lambda: predict_model(model, start, days), repeat)
    bare, _ = best_of(lambda: predict_model(model, start, days, polygons=False), repeat)
    steps = 20
    prop, _ = best_of(lambda: propagate(chain, start, [t0 + timedelta(seconds=steps * SAMPLE_DT_S)]), repeat)
    PT = [P.T.tocsr() for P in chain.P]

    def loop() -> np.ndarray:
        p = start.probability.copy()
        for k in range(steps):
            p = chain.P[min(k, len(PT) - 1)].T @ p
        return p

    base, _ = best_of(loop, repeat)
    last = fc.predictions[-1]
    return {
        "cells": chain.n,
        "sample_10d_s": full,
        "sample_10d_no_polygons_s": bare,
        "propagation_20_steps_s": prop,
        "bare_products_20_steps_s": base,
        "propagation_overhead": prop / base,
        "day10_area_km2": last.region(0.9).area_km2,
        "day10_outside": last.outside,
    }


def big_case(side: int, repeat: int) -> dict[str, Any]:
    t = time.perf_counter()
    chain = build_chain(double_gyre(ny=side, nx=side, amplitude=0.1, cell_m=1000.0), dt=3600.0, r=0.8, rule="image")
    build_s = time.perf_counter() - t
    n = chain.n
    start = posterior_start(np.full(n, 1.0 / n), np.datetime64("2024-01-01T00:00:00", "s"))
    day = start.time + np.timedelta64(86400, "s")
    per_day, run = best_of(lambda: propagate(chain, start, [day]), repeat)
    summary_s, pred = best_of(lambda: summarise(chain.grid, day, run.probability[0], float(run.outside[0])), 1)
    summary_s, pred = best_of(
        lambda: summarise(chain.grid, day, run.probability[0], float(run.outside[0]), polygons=False), repeat
    )
    polygon_s, _ = best_of(lambda: with_polygon(chain.grid, pred.region(0.9)), 1)
    full_s, _ = best_of(lambda: predict(chain, start, [day], polygons=False), 1)
    return {
        "cells": n,
        "nnz": int(chain.P[0].nnz),
        "build_s": build_s,
        "seconds_per_day": per_day,
        "seconds_per_step": per_day / 24.0,
        "summary_s": summary_s,
        "polygon_s": polygon_s,
        "predict_1d_s": full_s,
        "region90_cells": int((pred.region(0.9).cells >= 0).sum()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="about 10^5 cells instead of 10^6")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs (default 3)")
    args = ap.parse_args(argv)
    load_before = os.getloadavg()[0]
    sample = sample_case(max(args.repeat, 3))
    big = big_case(316 if args.quick else 1000, args.repeat)
    load_after = os.getloadavg()[0]
    print(f"sample ({sample['cells']} cells, 12 h steps): 10-day prediction at 10 times")
    print(f"  with polygons     {sample['sample_10d_s'] * 1000:8.1f} ms   (target well under 1 s)")
    print(f"  without polygons  {sample['sample_10d_no_polygons_s'] * 1000:8.1f} ms")
    print(f"  propagation / bare sparse products: {sample['propagation_overhead']:.2f}")
    print(f"double gyre ({big['cells']:,} cells, {big['nnz']:,} non-zeros, 1 h steps; built in {big['build_s']:.0f} s)")
    print(
        f"  propagation      {big['seconds_per_day']:8.2f} s per day of horizon ({big['seconds_per_step'] * 1000:.1f} ms per step)"
    )
    print(f"  summaries        {big['summary_s']:8.2f} s per time (90 % region: {big['region90_cells']:,} cells)")
    print(f"  90 % outline     {big['polygon_s']:8.2f} s")
    print(f"load average {load_before:.1f} before, {load_after:.1f} after (2 cores shared)")
    print(json.dumps({"sample": sample, "big": big, "load_before": load_before, "load_after": load_after}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
