"""Benchmark of :func:`driftloc.hmm.localize` on the shipped sample's model: what one upload of
the fleet service costs.

Usage::

    python bench/localize.py                 # 200 calls per case, T = 100
    python bench/localize.py --quick         # 50 calls per case
    python bench/localize.py --against HEAD~3  # also the implementation of a git revision

The model is the sample's first record (``driftloc/data/WCOFS_subset.nc``, dt = 12 h, 1,764 water
cells) with a :class:`~driftloc.hmm.CompassHMM` built once and reused, as the service does; the
logs are ``driftloc.simulate.simulate_chain`` drifters of ``--steps`` readings from random cells
(that stay in the domain), with the attractor groups (region labels, absorption) as in the
service. Cases, each measured over the same logs after a warm-up:

* ``localize``: the default (``method="auto"``: the fused single-thread passes on this model);
* ``checkpointed``: ``method="checkpointed"`` (blocked Viterbi, then checkpointed
  forward-backward: the path large models take);
* ``viterbi``: :func:`~driftloc.hmm.viterbi` alone (start distribution included), the floor
  the old implementation started from;
* ``heading``: the same logs as heading logs (:mod:`driftloc.hmm.headings`): one reading per
  step in degrees (true north) at the centre of the step's sector plus N(0, 10 deg) noise, none
  for an ``idle`` step; ``heading_magnetic`` the same readings in magnetic north (the WMM
  declination computed per call);
* ``against``: with ``--against REV``, ``localize`` of the HMM at that revision (``driftloc/hmm.py``
  or the ``driftloc/hmm/`` package, loaded from git as a scratch module; same model and logs).

The cases take turns in blocks of 10 calls, so the load of the shared machine weighs on them
alike.

With ``--large NYxNX`` (e.g. ``250x400``: 10^5 cells) the same is measured on a large grid: the
double-gyre chain of bench/viterbi.py (1 km cells, dt = 1 h, image rule), ``--large-calls``
calls of each case over 3 logs from random cells: ``localize`` (auto), ``fused`` and
``checkpointed`` (``method=``), ``fb_fused`` and ``fb_checkpointed``
(:func:`~driftloc.hmm.forward_backward` alone), and with ``--against`` the revision's default
``localize`` and ``forward_backward`` (``against``, ``fb_against``). The fused sweeps keep all
T + 1 forward vectors: ~20 bytes per cell and step for ``localize``.

With ``--members K`` the same logs are also localized over K forecast-error members
(:func:`driftloc.members.localize.localize_members`: the sample chain and K - 1 chains of
currents perturbed by 0.1 m/s at 35 km; ``--member-switch P`` for the switching member), with
``--member-calls`` calls, and one call of each kind is traced for its peak of allocated memory
(``tracemalloc``: numpy's arrays included).

Each call is timed in wall-clock and in CPU time of the calling thread (the kernels run on it);
the machine is shared, so the load average before and after is reported and CPU time is the
steadier figure. ``threads``: the same calls spread over 1 and 2 threads of one process (the
kernels release the GIL), as calls per second.

Prints a table, then as its LAST line one JSON object: ``localize_ms`` (median wall ms of the
default), ``localize_cpu_ms``, the other cases' medians, ``ratio_vs_checkpointed`` and
``ratio_vs_viterbi`` (their median / ``localize_ms``; ``cpu_ratio_*`` the same in CPU time),
``ratio_vs_against`` with ``--against``, ``heading_ms``, ``heading_cpu_ms``,
``heading_magnetic_ms`` and ``cpu_ratio_heading`` (heading CPU / default CPU), ``threads``, and with ``--large`` a ``large`` object
(``cells``, ``steps``, ``calls`` and ``<case>_ms`` / ``<case>_cpu_ms`` medians), and with
``--members`` a ``members`` object (``k``, ``switch``, ``calls``, ``members_ms``,
``members_cpu_ms``, ``cpu_ratio_per_member``: the members' CPU over K times the default's,
target <= 1; ``peak_mib`` and ``localize_peak_mib``: traced peaks of one call each).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np

from driftloc.analysis import Groups, analyze
from driftloc.cellmap import Chain, build_chain
from driftloc.errors import LeftDomainError
from driftloc.fields import double_gyre
from driftloc.hmm import CompassHMM, LocalizeOptions, forward_backward, localize, start_distribution, viterbi
from driftloc.log import CompassLog
from driftloc.roms import read_layer
from driftloc.simulate import simulate_chain

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "driftloc" / "data" / "WCOFS_subset.nc"
#: calls of one case in a row before the next case's turn
BLOCK = 10
FUSED, CHECKPOINTED = LocalizeOptions(method="fused"), LocalizeOptions(method="checkpointed")


def sample_model() -> tuple[Any, Groups, CompassHMM]:
    layer = read_layer(str(SAMPLE)).select_record(0)
    chain = build_chain(layer, dt=43200.0)
    return chain, analyze(chain.P[0], exit=chain.exit_probability(0)), CompassHMM(chain)


def make_logs(chain: Any, n: int, steps: int, seed: int) -> list[CompassLog]:
    """``n`` logs of ``steps`` readings from random cells (a start whose drifter leaves the domain
    through an open edge is drawn again)."""
    rng = np.random.default_rng(seed)
    logs: list[CompassLog] = []
    while len(logs) < n:
        try:
            logs.append(simulate_chain(chain, int(rng.integers(chain.n)), steps, rng).to_log(f"bench-{len(logs)}"))
        except LeftDomainError:
            continue
    return logs


def heading_logs(logs: list[CompassLog], dt: float, seed: int, north: str) -> list[CompassLog]:
    """The sector logs as heading logs (module docstring)."""
    rng = np.random.default_rng(seed)
    out = []
    for log in logs:
        t0 = log.start_time
        readings = [
            {
                "time": (t0 + timedelta(seconds=(t + 0.5) * dt)).isoformat(),
                "deg": float((45.0 * o + rng.normal(0, 10)) % 360),
            }
            for t, o in enumerate(log.observations.tolist())
            if o < 8
        ]
        data = log.model_dump(mode="json", exclude={"compass"})
        data.update(headings=readings, end_time=log.end_time.isoformat(), north=north)
        out.append(CompassLog.model_validate(data))
    return out


def timed(
    cases: dict[str, Callable[[CompassLog], Any]],
    logs: list[CompassLog],
    calls: int,
    clock: Callable[[], float] = time.thread_time,
) -> dict[str, dict[str, float]]:
    """Median, p90 wall ms and median CPU ms (``clock``: of the calling thread by default) of
    ``calls`` calls of each case cycling over ``logs``; the cases take turns in blocks of :data:`BLOCK` calls, so a change of load on the
    shared machine affects them alike while each block runs with its own data in cache (as
    back-to-back uploads would)."""
    names = list(cases)
    wall: dict[str, list[float]] = {nm: [] for nm in names}
    cpu: dict[str, list[float]] = {nm: [] for nm in names}
    for k0 in range(0, calls, BLOCK):
        for nm in names:
            for k in range(k0, min(k0 + BLOCK, calls)):
                log = logs[k % len(logs)]
                c0, w0 = clock(), time.perf_counter()
                cases[nm](log)
                wall[nm].append(time.perf_counter() - w0)
                cpu[nm].append(clock() - c0)
    out = {}
    for nm in names:
        w = 1000.0 * np.array(wall[nm])
        out[nm] = {
            "median_ms": float(np.median(w)),
            "p90_ms": float(np.percentile(w, 90)),
            "cpu_ms": float(1000.0 * np.median(cpu[nm])),
        }
    return out


def threaded(fn: Callable[[CompassLog], Any], logs: list[CompassLog], calls: int, workers: int) -> float:
    """Calls per second with ``workers`` threads sharing the model."""
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(fn, logs[:workers]))  # warm each thread's buffers
        t0 = time.perf_counter()
        list(pool.map(fn, (logs[k % len(logs)] for k in range(calls))))
        return calls / (time.perf_counter() - t0)


def load_revision(rev: str) -> Any:
    """The HMM at git revision ``rev`` (the module ``driftloc/hmm.py`` of older revisions, the
    package ``driftloc/hmm/`` of newer ones) as a scratch module ``hmm_against`` beside the current
    one: the package's own imports are renamed to the scratch name, its imports of the other
    driftloc modules resolve to the installed package's."""
    files = subprocess.run(
        ["git", "-C", str(ROOT), "ls-tree", "-r", "--name-only", rev, "--", "driftloc/hmm.py", "driftloc/hmm"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    if not files:
        raise SystemExit(f"--against {rev}: no driftloc/hmm.py or driftloc/hmm/ at that revision")
    root = Path(tempfile.mkdtemp(prefix="bench-hmm-"))
    for name in (f for f in files if f.endswith(".py")):
        src = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{rev}:{name}"], check=True, capture_output=True, text=True
        ).stdout
        rel = Path(name).relative_to("driftloc")
        dest = root / ("hmm_against.py" if rel == Path("hmm.py") else Path("hmm_against", *rel.parts[1:]))
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_text(re.sub(r"\bdriftloc\.hmm\b", "hmm_against", src))
    sys.path.insert(0, str(root))
    return importlib.import_module("hmm_against")


def large_grid(spec: str, steps: int, calls: int, seed: int, old: Any | None) -> dict[str, Any]:
    """The cases of ``--large`` on a ``NYxNX`` double-gyre grid (see the module docstring)."""
    ny, nx = (int(v) for v in spec.lower().split("x"))
    chain: Chain = build_chain(double_gyre(ny=ny, nx=nx, amplitude=0.1, cell_m=1000.0), dt=3600.0, r=0.8, rule="image")
    hmm = CompassHMM(chain)
    logs = make_logs(chain, 3, steps, seed)
    grid = chain.grid
    cases: dict[str, Callable[[CompassLog], Any]] = {
        "localize": lambda log: localize(hmm, log),
        "fused": lambda log: localize(hmm, log, FUSED),
        "checkpointed": lambda log: localize(hmm, log, CHECKPOINTED),
        "fb_fused": lambda log: forward_backward(hmm, log.observations, _start(grid, log), method="fused"),
        "fb_checkpointed": lambda log: forward_backward(
            hmm, log.observations, _start(grid, log), method="checkpointed"
        ),
    }
    if old is not None:
        old_hmm = old.CompassHMM(chain)
        cases["against"] = lambda log: old.localize(old_hmm, log)
        cases["fb_against"] = lambda log: old.forward_backward(old_hmm, log.observations, _start(grid, log))
    for fn in cases.values():  # compile / load the kernels, build the structures
        fn(logs[0])
    a, b = cases["fused"](logs[0]), cases["checkpointed"](logs[0])
    assert np.array_equal(a.cells, b.cells) and np.array_equal(a.credible.n_cells, b.credible.n_cells)
    res = timed(cases, logs, calls, clock=time.process_time)  # the parallel kernels' threads too
    out: dict[str, Any] = {"cells": int(chain.n), "steps": steps, "calls": calls}
    for name, r in res.items():
        out[f"{name}_ms"] = round(r["median_ms"], 1)
        out[f"{name}_cpu_ms"] = round(r["cpu_ms"], 1)
    return out


def member_case(
    args: argparse.Namespace,
    chain: Any,
    hmm: CompassHMM,
    groups: Groups,
    logs: list[CompassLog],
    base: dict[str, float],
) -> dict[str, Any]:
    """The ``--members`` case: timings over the logs and the traced peak of one call."""
    from driftloc.members import Perturbation, perturbed_members_of_chain
    from driftloc.members.localize import MemberModel, localize_members

    members = perturbed_members_of_chain(chain, args.members, Perturbation(0.1, 35.0), seed=args.seed)
    model = MemberModel.of(members, first=hmm, switch=args.member_switch)

    def run(log: CompassLog) -> Any:
        return localize_members(model, log, groups=groups)

    for log in logs[:2]:  # the members' structures, as a service keeps them
        run(log)
    res = timed({"members": run}, logs, args.member_calls)["members"]
    peaks = []
    for fn in (run, lambda log: localize(hmm, log, groups=groups)):
        tracemalloc.start()
        fn(logs[0])
        peaks.append(tracemalloc.get_traced_memory()[1] / 2**20)
        tracemalloc.stop()
    return {
        "k": args.members,
        "switch": args.member_switch,
        "calls": args.member_calls,
        "members_ms": round(res["median_ms"], 2),
        "members_cpu_ms": round(res["cpu_ms"], 2),
        "cpu_ratio_per_member": round(res["cpu_ms"] / (args.members * base["cpu_ms"]), 2),
        "peak_mib": round(peaks[0], 1),
        "localize_peak_mib": round(peaks[1], 1),
    }


def _start(grid: Any, log: CompassLog) -> np.ndarray:
    """The deterministic start distribution of a log's start fix."""
    return start_distribution(grid, log.start.lon, log.start.lat)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="50 calls per case instead of 200")
    ap.add_argument("--calls", type=int, default=None, help="calls per case (default 200)")
    ap.add_argument("--steps", type=int, default=100, help="readings per log (default 100)")
    ap.add_argument("--logs", type=int, default=50, help="distinct logs cycled over (default 50)")
    ap.add_argument(
        "--against",
        metavar="REV",
        default=None,
        help="also time localize() of the HMM (driftloc/hmm.py or driftloc/hmm/) at this git revision",
    )
    ap.add_argument("--large", metavar="NYxNX", default=None, help="also a large double-gyre grid, e.g. 250x400")
    ap.add_argument("--large-calls", type=int, default=6, help="calls per case on the large grid (default 6)")
    ap.add_argument("--members", type=int, default=0, metavar="K", help="also localize over K members")
    ap.add_argument(
        "--member-switch", type=float, default=None, metavar="P", help="switching member (default: persistent)"
    )
    ap.add_argument("--member-calls", type=int, default=20, help="calls of the members case (default 20)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    calls = args.calls or (50 if args.quick else 200)
    load_before = os.getloadavg()

    chain, groups, hmm = sample_model()
    logs = make_logs(chain, args.logs, args.steps, args.seed)
    grid = chain.grid

    def run_default(log: CompassLog) -> Any:
        return localize(hmm, log, groups=groups)

    def run_checkpointed(log: CompassLog) -> Any:
        return localize(hmm, log, CHECKPOINTED, groups=groups)

    def run_viterbi(log: CompassLog) -> Any:
        return viterbi(hmm, log.observations, _start(grid, log))

    headings = {id(a): b for a, b in zip(logs, heading_logs(logs, chain.dt, args.seed, "true"), strict=True)}
    magnetic = {id(a): b for a, b in zip(logs, heading_logs(logs, chain.dt, args.seed, "magnetic"), strict=True)}
    cases: dict[str, Callable[[CompassLog], Any]] = {
        "localize": run_default,
        "checkpointed": run_checkpointed,
        "viterbi": run_viterbi,
        "heading": lambda log: localize(hmm, headings[id(log)], groups=groups),
        "heading_magnetic": lambda log: localize(hmm, magnetic[id(log)], groups=groups),
    }
    old = load_revision(args.against) if args.against else None
    if old is not None:
        old_hmm = old.CompassHMM(chain)
        cases["against"] = lambda log: old.localize(old_hmm, log, groups=groups)

    for fn in cases.values():  # compile / load the kernels, build the structures
        for log in logs[:3]:
            fn(log)
    # the default and the checkpointed path agree (cells, sizes exactly; floats to rounding)
    for log in logs[:10]:
        a, b = run_default(log), run_checkpointed(log)
        assert np.array_equal(a.cells, b.cells) and a.log_probability == b.log_probability
        assert np.array_equal(a.credible.n_cells, b.credible.n_cells)
        assert np.allclose(a.posterior, b.posterior, rtol=1e-12, atol=0.0)

    results = timed(cases, logs, calls)
    rate1 = threaded(run_default, logs, calls, 1)
    rate2 = threaded(run_default, logs, calls, 2)
    large = None if args.large is None else large_grid(args.large, args.steps, args.large_calls, args.seed, old)
    members = None if args.members < 2 else member_case(args, chain, hmm, groups, logs, results["localize"])
    load_after = os.getloadavg()

    print(
        f"localize on the sample model: N = {chain.n:,} cells, T = {args.steps}, {calls} calls per case, "
        f"{len(logs)} distinct logs"
    )
    print(f"{'case':<14}{'median ms':>12}{'p90 ms':>10}{'CPU ms':>10}{'x default':>11}")
    base = results["localize"]["median_ms"]
    base_cpu = results["localize"]["cpu_ms"]
    for name, r in results.items():
        print(
            f"{name:<14}{r['median_ms']:>12.3f}{r['p90_ms']:>10.3f}{r['cpu_ms']:>10.3f}{r['median_ms'] / base:>11.2f}"
        )
    print(
        f"threads (default): {rate1:.0f} calls/s on 1, {rate2:.0f} calls/s on 2 "
        f"(x{rate2 / rate1:.2f}); {os.cpu_count()} CPUs"
    )
    if large is not None:
        print(f"large grid: N = {large['cells']:,} cells, T = {large['steps']}, {large['calls']} calls per case")
        print(f"{'case':<16}{'median ms':>12}{'CPU ms':>10}{'x localize':>12}")
        names = [k[: -len("_cpu_ms")] for k in large if k.endswith("_cpu_ms")]
        for nm in names:
            ratio = large[f"{nm}_ms"] / large["localize_ms"]
            print(f"{nm:<16}{large[f'{nm}_ms']:>12.1f}{large[f'{nm}_cpu_ms']:>10.1f}{ratio:>12.2f}")
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f}")

    out: dict[str, Any] = {
        "localize_ms": round(base, 3),
        "localize_cpu_ms": round(results["localize"]["cpu_ms"], 3),
        "localize_p90_ms": round(results["localize"]["p90_ms"], 3),
        "checkpointed_ms": round(results["checkpointed"]["median_ms"], 3),
        "viterbi_ms": round(results["viterbi"]["median_ms"], 3),
        "ratio_vs_checkpointed": round(results["checkpointed"]["median_ms"] / base, 2),
        "ratio_vs_viterbi": round(results["viterbi"]["median_ms"] / base, 2),
        "cpu_ratio_vs_checkpointed": round(results["checkpointed"]["cpu_ms"] / base_cpu, 2),
        "cpu_ratio_vs_viterbi": round(results["viterbi"]["cpu_ms"] / base_cpu, 2),
        "heading_ms": round(results["heading"]["median_ms"], 3),
        "heading_cpu_ms": round(results["heading"]["cpu_ms"], 3),
        "heading_magnetic_ms": round(results["heading_magnetic"]["median_ms"], 3),
        "cpu_ratio_heading": round(results["heading"]["cpu_ms"] / base_cpu, 2),
        "cells": int(chain.n),
        "steps": args.steps,
        "calls": calls,
        "threads": {
            "calls_per_s_1": round(rate1, 1),
            "calls_per_s_2": round(rate2, 1),
            "speedup": round(rate2 / rate1, 2),
        },
        "load_avg": [round(load_before[0], 2), round(load_after[0], 2)],
    }
    if args.against:
        out["against"] = args.against
        out["against_ms"] = round(results["against"]["median_ms"], 3)
        out["against_cpu_ms"] = round(results["against"]["cpu_ms"], 3)
        out["ratio_vs_against"] = round(results["against"]["median_ms"] / base, 2)
        out["cpu_ratio_vs_against"] = round(results["against"]["cpu_ms"] / base_cpu, 2)
    if large is not None:
        out["large"] = large
    if members is not None:
        kind = "persistent" if members["switch"] is None else f"switch {members['switch']:g}"
        print(
            f"members: K = {members['k']} ({kind}): "
            f"{members['members_ms']:.1f} ms ({members['members_cpu_ms']:.1f} CPU ms) per log, "
            f"{members['cpu_ratio_per_member']:.2f} x K x the default's CPU; traced peak {members['peak_mib']:.1f} MiB "
            f"against {members['localize_peak_mib']:.1f} MiB for one member"
        )
        out["members"] = members
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
