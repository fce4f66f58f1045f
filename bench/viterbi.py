"""Benchmark of driftloc's sparse Viterbi (driftloc.hmm) against hmmlearn, and alone at scale.

Usage::

    python bench/viterbi.py           # hmmlearn at N = 4,096; ours at 10^5 and 10^6 cells, T = 1000
    python bench/viterbi.py --quick   # hmmlearn at N = 2,500; ours at 10^5 cells, T = 200 (< 60 s)

Prints a human-readable table, then, as the LAST stdout line, one JSON object.

What is measured (all wall-clock seconds, best of ``--repeat`` runs for the small cases):

* ``ratio_vs_hmmlearn``: hmmlearn ``CategoricalHMM.decode(algorithm="viterbi")`` (dense,
  O(T N^2)) time divided by ours on the same model, T = 100. The model uses the state-emission
  ("flow") option so hmmlearn can represent it; hmmlearn gets T + 1 symbols, the last one a
  dummy that every state emits with probability 1/2 (all other emission probabilities halved),
  so its log-probability is ours plus (T + 1) log(1/2): both are checked to be equal. "ours" is a
  decode on prepared per-chain structures (:class:`driftloc.hmm.CompassHMM`, built once per
  model and shared by all logs); ``ratio_cold`` also counts building them.
* ``sizes``: our Viterbi alone on double-gyre chains (driftloc.fields, ``rule="image"``, 1 km
  cells, dt = 1 h) with a UNIFORM start, so every cell is alive at every step (the worst case).
  Each size runs in a fresh subprocess; ``peak_mib`` is the growth of the process's peak
  resident set (VmHWM, reset through /proc/self/clear_refs just before the measured part after
  a malloc_trim, or the ru_maxrss delta where that is unavailable) or tracemalloc's peak of
  numpy allocations (``numpy_peak_mib``), whichever is larger, while preparing the structures
  and decoding, on top of the chain itself. ``seconds`` is the decode alone,
  ``prepare_seconds`` the structure build.

The machine is shared: the load average before and after is reported with the results.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import resource
import subprocess
import sys
import time
import tracemalloc
from typing import Any

import numpy as np

from driftloc.cellmap import Chain, build_chain
from driftloc.compass import move_direction
from driftloc.fields import double_gyre
from driftloc.hmm import CompassHMM, Emission, viterbi

CELL_M = 1000.0
DT = 3600.0


def gyre_chain(ny: int, nx: int) -> Chain:
    """Double-gyre chain on a ``ny x nx`` grid of 1 km cells (image rule: cheap to build)."""
    return build_chain(double_gyre(ny=ny, nx=nx, amplitude=0.1, cell_m=CELL_M), dt=DT, r=0.8,
                       rule="image")


def simulate_readings(hmm: CompassHMM, start: int, steps: int, seed: int) -> np.ndarray:
    """Readings of a drifter drawn from the chain, with compass noise from the emission."""
    rng = np.random.default_rng(seed)
    P = hmm.chain.P[0]
    x = np.empty(steps + 1, dtype=np.int64)
    x[0] = start
    for t in range(steps):
        lo, hi = P.indptr[x[t]], P.indptr[x[t] + 1]
        x[t + 1] = rng.choice(P.indices[lo:hi], p=P.data[lo:hi])
    if hmm.emission.kind == "flow":
        true = hmm.emission.state_symbols(hmm.chain, 0)[x[:-1]]
    else:
        true = move_direction(hmm.chain.grid, x[:-1], x[1:])
    cdf = np.cumsum(hmm.Q[true], axis=1)
    u = rng.random(steps)[:, None]
    return np.minimum((u > cdf).sum(axis=1), 8).astype(np.int8)


def best_of(fn: Any, repeat: int) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def compare_hmmlearn(side: int, steps: int, repeat: int) -> dict[str, Any]:
    from hmmlearn.hmm import CategoricalHMM

    chain = gyre_chain(side, side)
    n = chain.n
    emission = Emission(kind="flow")
    start = n // 2 + side // 2
    pi = np.zeros(n)
    pi[start] = 1.0
    obs = simulate_readings(CompassHMM(chain, emission), start, steps, seed=1)

    viterbi(CompassHMM(chain, emission), obs[:3], pi)  # make sure the JIT cache is loaded
    t_cold, _ = best_of(lambda: viterbi(CompassHMM(chain, emission), obs, pi), repeat)
    hmm = CompassHMM(chain, emission)
    viterbi(hmm, obs, pi)
    t_ours, ours = best_of(lambda: viterbi(hmm, obs, pi), repeat)

    sym = emission.state_symbols(chain, 0)
    B = np.empty((n, 10))
    B[:, :9] = 0.5 * hmm.Q[sym]
    B[:, 9] = 0.5
    model = CategoricalHMM(n_components=n, n_features=10, init_params="", params="")
    model.startprob_ = pi
    model.transmat_ = chain.P[0].toarray()
    model.emissionprob_ = B
    X = np.append(obs, 9).reshape(-1, 1)
    t0 = time.perf_counter()
    their_lp, their_path = model.decode(X, algorithm="viterbi")
    t_theirs = time.perf_counter() - t0
    del model

    ours_lp = ours.log_probability + (steps + 1) * np.log(0.5)
    diff = abs(ours_lp - their_lp)
    return {
        "cells": n, "steps": steps, "emission": "flow",
        "ours_seconds": t_ours, "ours_cold_seconds": t_cold, "hmmlearn_seconds": t_theirs,
        "ratio_vs_hmmlearn": t_theirs / t_ours, "ratio_cold": t_theirs / t_cold,
        "ours_log_probability": float(ours_lp), "hmmlearn_log_probability": float(their_lp),
        "log_probability_abs_diff": float(diff),
        "log_probability_equal": bool(diff <= 1e-6 * max(1.0, abs(their_lp))),
        "same_path": bool(np.array_equal(ours.path[:-1], their_path)),
    }


def _status_mib() -> dict[str, float]:
    out = {}
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(("VmHWM", "VmRSS")):
                    key, val = line.split(":")
                    out[key] = int(val.split()[0]) / 1024.0
    except OSError:
        pass
    return out


def _trim_heap() -> None:
    """Return freed heap memory to the OS (glibc), so that RSS growth reflects new allocations."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def child(ny: int, nx: int, steps: int, threads: int | None) -> dict[str, Any]:
    """Run in a fresh process: build the chain (not measured), then prepare + decode."""
    t0 = time.perf_counter()
    chain = gyre_chain(ny, nx)
    t_chain = time.perf_counter() - t0
    n = chain.n
    obs = simulate_readings(CompassHMM(chain), start=n // 2 + nx // 2, steps=steps, seed=2)
    pi = np.full(n, 1.0 / n)
    # load the JIT cache on a tiny problem so compilation/loading is not timed
    small = gyre_chain(8, 8)
    viterbi(small, obs[:5], np.full(small.n, 1.0 / small.n))
    gc.collect()
    _trim_heap()

    base = _status_mib().get("VmRSS", 0.0)
    reset = _reset_peak()
    maxrss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    tracemalloc.start()
    t1 = time.perf_counter()
    hmm = CompassHMM(chain)
    pred = hmm.predecessors(0)
    t2 = time.perf_counter()
    res = viterbi(hmm, obs, pi, threads=threads)
    t3 = time.perf_counter()
    _, np_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    st = _status_mib()
    if reset and "VmHWM" in st:
        rss_peak = st["VmHWM"] - base
        how = "VmHWM delta (clear_refs reset)"
    else:
        rss_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0 - maxrss0
        how = "ru_maxrss delta"
    return {
        "cells": n, "steps": steps, "seconds": t3 - t2, "prepare_seconds": t2 - t1,
        "peak_mib": max(rss_peak, np_peak / 2**20), "rss_peak_mib": rss_peak,
        "rss_peak_method": how, "numpy_peak_mib": np_peak / 2**20,
        "edges": int(chain.P[0].nnz), "max_indegree": pred.max_indegree,
        "slot_dtype": "uint8" if pred.max_indegree <= 255 else "uint16",
        "ns_per_edge_step": (t3 - t2) / (chain.P[0].nnz * steps) * 1e9,
        "chain_build_seconds": t_chain, "log_probability": res.log_probability,
        "start": "uniform", "threads": "auto" if threads is None else threads,
    }


def run_child(ny: int, nx: int, steps: int, threads: int | None) -> dict[str, Any]:
    cmd = [sys.executable, os.path.abspath(__file__), "--child", str(ny), str(nx), str(steps)]
    if threads is not None:
        cmd += ["--threads", str(threads)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def thread_scaling(side: int, steps: int, repeat: int) -> dict[str, Any]:
    """Decode time with 1 numba thread vs all (parallel over destinations)."""
    import numba

    chain = gyre_chain(side, side)
    hmm = CompassHMM(chain)
    obs = simulate_readings(hmm, chain.n // 2, steps, seed=3)
    pi = np.full(chain.n, 1.0 / chain.n)
    viterbi(hmm, obs, pi)
    full = numba.get_num_threads()
    t_par, _ = best_of(lambda: viterbi(hmm, obs, pi), repeat)
    numba.set_num_threads(1)
    try:
        t_ser, _ = best_of(lambda: viterbi(hmm, obs, pi), repeat)
    finally:
        numba.set_num_threads(full)
    return {"cells": chain.n, "steps": steps, "threads": full, "seconds_1_thread": t_ser,
            "seconds_all_threads": t_par, "speedup": t_ser / t_par}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, < 60 s")
    ap.add_argument("--repeat", type=int, default=3, help="runs per small case (best is kept)")
    ap.add_argument("--threads", type=int, default=None,
                    help="parallel parts for the size runs (default: automatic)")
    ap.add_argument("--child", nargs=3, type=int, metavar=("NY", "NX", "T"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(*args.child, threads=args.threads)))
        return 0

    load0 = os.getloadavg()
    t_start = time.perf_counter()
    if args.quick:
        cmp_side, sizes, scale = 50, [(250, 400, 200)], (200, 100)
    else:
        cmp_side, sizes, scale = 64, [(250, 400, 1000), (1000, 1000, 1000)], (316, 200)
    cmp = compare_hmmlearn(cmp_side, 100, args.repeat)
    print(f"hmmlearn comparison, N = {cmp['cells']:,}, T = {cmp['steps']} (flow emission)")
    print(f"  hmmlearn decode        {cmp['hmmlearn_seconds']:10.4f} s")
    print(f"  driftloc viterbi       {cmp['ours_seconds']:10.4f} s   "
          f"(incl. building structures {cmp['ours_cold_seconds']:.4f} s)")
    print(f"  ratio                  {cmp['ratio_vs_hmmlearn']:10.1f} x   "
          f"(cold {cmp['ratio_cold']:.1f} x)")
    print(f"  log-probability        ours {cmp['ours_log_probability']:.6f}  hmmlearn "
          f"{cmp['hmmlearn_log_probability']:.6f}  equal: {cmp['log_probability_equal']}  "
          f"same path: {cmp['same_path']}")

    results = []
    print()
    print(f"{'cells':>10} {'steps':>6} {'decode s':>9} {'prep s':>7} {'peak MiB':>9} "
          f"{'numpy MiB':>9} {'ns/edge':>8} {'slots':>6}")
    for ny, nx, steps in sizes:
        r = run_child(ny, nx, steps, args.threads)
        results.append(r)
        print(f"{r['cells']:>10,} {r['steps']:>6} {r['seconds']:>9.2f} {r['prepare_seconds']:>7.2f}"
              f" {r['peak_mib']:>9.0f} {r['numpy_peak_mib']:>9.0f} {r['ns_per_edge_step']:>8.2f}"
              f" {r['slot_dtype']:>6}")
    scaling = thread_scaling(*scale, repeat=args.repeat)
    print(f"\nthreads: {scaling['threads']}, speedup over 1 thread at N = {scaling['cells']:,}, "
          f"T = {scaling['steps']}: {scaling['speedup']:.2f} x")
    load1 = os.getloadavg()
    total = time.perf_counter() - t_start
    print(f"load average {load0[0]:.2f} -> {load1[0]:.2f}; total {total:.1f} s")
    out = {
        "benchmark": "viterbi", "quick": bool(args.quick),
        "ratio_vs_hmmlearn": cmp["ratio_vs_hmmlearn"],
        "hmmlearn": cmp, "sizes": results, "threads": scaling,
        "machine": {"cpus": os.cpu_count(), "load_avg_start": load0[0], "load_avg_end": load1[0]},
        "total_seconds": total,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
