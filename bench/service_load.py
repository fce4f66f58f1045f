"""Benchmark: log uploads against the running fleet service, on SQLite and on PostgreSQL.

Usage: ``python bench/service_load.py [--quick] [--uploads N] [--clients C] [--workers W]
[--db sqlite,postgresql] [--pg-url URL] [--soak [--duration S] [--sample-every S]
[--misbehave [--misbehave-only KINDS] [--misbehave-nice N]]]``

The figure it leads with is the server's CPU time per upload: the CPU milliseconds (user +
system, read from /proc before and after the run) that all processes of ``driftloc-service
serve`` spent, divided by the uploads. It does not depend on how many cores the machine has or
what else runs on it the way uploads/s does: on C idle cores the ceiling is about
``C * 1000 / server CPU ms`` uploads/s. Goal: <= 6 ms per 100-step upload on the sample model,
0 errors.

For each database the script creates a fresh database (a temp SQLite file, or a uniquely named
PostgreSQL database dropped afterwards), migrates it, registers the shipped sample's model (built
once into a temp directory), creates one drifter API key per drifter, starts ``driftloc-service
serve`` as a uvicorn subprocess on 127.0.0.1 (loopback only) at a free port with one worker on
SQLite and two on PostgreSQL (``--workers`` sets both) and waits for ``/readyz``. C concurrent
clients (one asyncio loop, aiohttp) then post distinct simulated 100-step logs
(``driftloc.simulate``: the sample model's own chain, start 2024-10-17T06:00Z) spread over 50
drifters, each with its drifter's key. Each client behaves like a drifter surfacing: a new TCP
connection per upload, closed after the answer (no keep-alive connection that stays on one
worker). Every answer other than 201 counts as an error.

* default: N logs, bounded by a time cap;
* ``--soak``: uploads without pause for ``--duration`` seconds (default 300), the server's
  resident memory (all its processes) sampled every ``--sample-every`` seconds: memory must stay
  flat once warm (after ``--warmup`` seconds, 60: each worker loads the model at its first
  upload): ``rss_growth_mb``, the median of the last fifth of the warm samples minus that of the
  first fifth, and ``rss_slope_mb_per_min``, their least-squares slope; the error rate 0.
* ``--soak --misbehave``: the same soak with a misbehaving client beside the honest drifters
  (``bench/misbehaving.py``, in a process of its own: unknown keys at a high rate, oversized and
  malformed bodies, duplicate storms, from two other loopback addresses; ``--misbehave-only
  KINDS`` runs some of them); goal: the honest uploads' p99 under 250 ms with 0 errors and 0 lost
  logs (every honest upload stored). Just before it the same honest load runs alone for as long
  (``alone``), so that the ratios ``honest_p50_vs_alone`` and ``honest_p99_vs_alone`` compare two
  phases of one run on the same machine; goal (issue 25): ``honest_p99_vs_alone`` at most 1.5,
  0 errors, 0 lost logs. The misbehaving client shares the machine, so it runs at the lowest CPU
  priority (``--misbehave-nice``, 19): its own CPU time is ``misbehaving.cpu_s``, and what it
  costs the server is ``server_cpu_ms_per_misbehaving_request`` and
  ``server_cpu_ms_per_refused_request`` (the server's CPU beside it less its honest uploads at the
  CPU per upload measured alone; refused: 401, 403, 413, 422, 429 or closed). The per-key upload
  rate is off here (``DRIFTLOC_UPLOAD_BURST=0``): 50 keys carry a fleet's uploads compressed into
  minutes. ``bench/request_cost.py`` gives what each kind of request costs the server.

Prints one line per database, then as its LAST line one JSON object::

    {"sqlite": {"server_cpu_ms_per_upload", "uploads_per_s", "p50_ms", "p99_ms", "errors",
                "uploads", "clients", "workers", "seconds", "client_cpu_ms_per_upload",
                "connections_per_worker", "localize_per_s", "localize_all_cpus_per_s",
                "ratio_vs_localize", "steps", "connection_per_upload",
                "server_cpu_ms_target", "server_cpu_within_target", "localize_cpu_ms",
                "server_cpu_vs_localize", "server_cpu_vs_localize_target",
                "server_cpu_vs_localize_within_target"
                [, PostgreSQL: "database_cpu_ms_per_upload"]
                [, soak: "soak_s", "error_rate", "rss_mb_start", "rss_mb_warm", "rss_mb_end",
                   "rss_mb_max", "rss_growth_mb", "rss_slope_mb_per_min", "rss_samples"]
                [, soak --misbehave: "misbehaving" (its answers by kind and status, "requests",
                   "kinds", "cpu_s"), "honest_p99_ms", "honest_errors", "honest_uploads",
                   "honest_stored", "honest_done", "lost_logs", "honest_p99_target_ms",
                   "honest_within_target", "alone" {"uploads_per_s", "p50_ms", "p99_ms", "errors",
                   "uploads", "seconds", "server_cpu_s"}, "honest_p50_vs_alone", "honest_p99_vs_alone",
                   "misbehaving_refused", "misbehaving_storm_logs", "server_cpu_s_beside", "server_cpu_ms_per_honest_upload_alone",
                   "server_cpu_ms_per_misbehaving_request", "server_cpu_ms_per_refused_request",
                   "honest_p99_vs_alone_target", "honest_p99_vs_alone_within_target"]},
     "postgresql": {...}}

``localize_cpu_ms``: the CPU time (ms) of one localization of the same logs as the service
runs it (:func:`service.ingest.pipeline.localize_loaded`), in one thread of this process just
before the run; ``server_cpu_vs_localize``: the server's CPU time per upload over it, what an
upload costs beyond its localization (a CPU-time ratio of one run: unlike the rates below it does
not move with the machine's other load); goal ``server_cpu_vs_localize_target`` (1.3).

``connections_per_worker``: the client connections each server worker held, sampled every
0.5 s during the run (mean, busiest worker first). ``localize_per_s`` and
``localize_all_cpus_per_s``: localizations per second of the same logs in this process, in one
thread and in one thread per CPU, measured just before the run: the machine's speed at the time
(a shared VM's cores change speed with the host's load); ``ratio_vs_localize``: uploads/s over
the all-CPU figure (an upload also parses, stores and answers, so well below 1).

Latency is measured at the client, from opening the connection to reading the whole response.
Clients and server share the machine; the CPU time the client spent per upload is reported
too. On PostgreSQL the backends serving the run's database share the machine as well:
``database_cpu_ms_per_upload`` (their CPU time over the run, read from /proc).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import multiprocessing
import os
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import aiohttp
import numpy as np

from driftloc.errors import LeftDomainError

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/, for its misbehaving client
import misbehaving  # noqa: E402
from misbehaving import ROGUE_DRIFTER  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root, for tests.support
from tests.support.localserver import (  # noqa: E402 (after the path it is found on)
    LocalService,
    process_cpu_seconds,
    running_service,
    scratch_database,
)

START = datetime(2024, 10, 17, 6, 0, tzinfo=UTC)
DRIFTERS = 50
STEPS = 100
#: the goal for the server's CPU time per 100-step upload on the sample model (ms)
SERVER_CPU_MS_TARGET = 6.0
#: the goal for the server's CPU time per upload over one localization's (issue 21)
SERVER_CPU_VS_LOCALIZE_TARGET = 1.3
#: the goal for the honest uploads' p99 (ms) in a soak beside the misbehaving client (issue 17)
HONEST_P99_TARGET_MS = 250.0
#: the goal for the honest p99 beside the misbehaving client against the same load alone (issue 25)
HONEST_P99_VS_ALONE_TARGET = 1.5
#: seconds each server may take to answer /readyz (workers load the model and its kernels at
#: start, for minutes when other processes load the machine)
READY_TIMEOUT_S = 300.0
#: the server's body limit in the benchmark (the service's default)
MAX_BODY_BYTES = 2_000_000
#: ``serve`` workers per database unless ``--workers`` says: SQLite is served by one process
DEFAULT_WORKERS = {"sqlite": 1, "postgresql": 2}
Upload = tuple[str, bytes]  # (drifter id, JSON body)


def drifter_of(i: int) -> str:
    return f"drifter-{i % DRIFTERS}"


def simulate(model_dir: Path, n: int, seed: int = 0) -> list[dict[str, Any]]:
    """N simulated logs (JSON documents) on the model in ``model_dir``."""
    from driftloc.model import load_model
    from driftloc.simulate import simulate_chain

    model = load_model(model_dir)
    rng = np.random.default_rng(seed)
    docs: list[dict[str, Any]] = []
    while len(docs) < n:
        try:  # open edges: a drifter may leave the domain; those starts are drawn again
            sim = simulate_chain(model.chain, int(rng.integers(model.chain.n)), STEPS, rng, start_time=START)
        except LeftDomainError:
            continue
        docs.append(sim.to_log(f"sim-{len(docs)}").model_dump(mode="json"))
    return docs


def localize_rates(
    model_dir: Path, docs: list[dict[str, Any]], seconds: float = 1.0
) -> tuple[float, float, float]:
    """Localizations per second of the logs ``docs`` on the model in ``model_dir``, prepared and
    localized as the service does it (:func:`service.ingest.pipeline.localize_loaded`), in one
    thread of this process and in as many threads as there are CPUs (the kernels release the
    GIL): how fast the machine is right now; and the CPU milliseconds of one localization in
    the one thread. The cores of a shared VM change speed with what the host runs (here by up
    to 1.7x, with no steal time reported), so a run's uploads/s is best read against figures
    taken just before it, and its server CPU time against the localization's."""
    from concurrent.futures import ThreadPoolExecutor

    from driftloc.log import CompassLog
    from driftloc.model import load_model
    from service.ingest.pipeline import IngestOptions, localize_loaded
    from service.storage.modelcache import prepare

    loaded = prepare(load_model(model_dir))
    logs = [CompassLog.model_validate(doc) for doc in docs[:50]]
    options = IngestOptions()

    def rate(offset: int) -> tuple[float, float]:
        calls, t0, cpu0 = 0, time.perf_counter(), time.thread_time()
        while (elapsed := time.perf_counter() - t0) < seconds:
            localize_loaded(loaded, logs[(offset + calls) % len(logs)], options)
            calls += 1
        return calls / elapsed, 1000 * (time.thread_time() - cpu0) / calls

    cpus = len(os.sched_getaffinity(0))
    rate(0)  # warm: the kernels and the model's tables
    one, cpu_ms = rate(0)
    with ThreadPoolExecutor(cpus) as pool:
        return one, sum(r for r, _ in pool.map(rate, range(0, 7 * cpus, 7))), cpu_ms


class ConnectionSampler:
    """The client connections each worker of ``service`` holds, sampled every ``every_s``
    seconds in a background thread while the block runs; :meth:`mean_per_worker` the mean
    per worker, busiest first (an even split shows the load reached every worker)."""

    def __init__(self, service: LocalService, every_s: float = 0.5) -> None:
        self.service, self.every_s = service, every_s
        self.samples: list[list[int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            with contextlib.suppress(OSError):
                self.samples.append(sorted(self.service.worker_connections().values(), reverse=True))

    def __enter__(self) -> ConnectionSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def mean_per_worker(self) -> list[float]:
        if not self.samples:
            return []
        return [round(float(x), 1) for x in np.mean(np.asarray(self.samples, dtype=np.float64), axis=0)]


def uploads(docs: list[dict[str, Any]], *, cycle: bool = False, run: str | None = None) -> Iterator[Upload]:
    """Distinct uploads from ``docs`` (a new log id ``bench-{run}-{i}`` each time; with ``cycle``,
    without end)."""
    run = run or uuid.uuid4().hex[:6]
    source = itertools.cycle(docs) if cycle else iter(docs)
    for i, doc in enumerate(source):
        yield drifter_of(i), json.dumps({**doc, "log_id": f"bench-{run}-{i}"}).encode()


def prepare(url: str, model_dir: Path) -> dict[str, str]:
    """Migrate the database, register the model (what ``driftloc-service migrate`` and
    ``register`` do) and create a drifter key per drifter (``keys create``); the keys."""
    from service.storage.engine import make_engine, make_sessionmaker
    from service.storage.keys import create_key
    from service.storage.migrate import upgrade
    from service.storage.modelcache import ModelCache
    from service.storage.registry import ModelRegistry

    engine = make_engine(url, pool_size=1)
    try:
        upgrade(engine)
        with make_sessionmaker(engine)() as session:
            ModelRegistry(model_dir.parent, ModelCache(1)).register(session, str(model_dir))
            keys = {
                drifter_of(i): create_key(session, "drifter", drifter_id=drifter_of(i), name="bench").key
                for i in range(DRIFTERS)
            }
            keys[ROGUE_DRIFTER] = create_key(session, "drifter", drifter_id=ROGUE_DRIFTER, name="bench: rogue").key
            return keys
    finally:
        engine.dispose()


async def load(base: str, work: Iterator[Upload], keys: dict[str, str], clients: int, seconds: float) -> dict[str, Any]:
    """Post the uploads of ``work`` from ``clients`` concurrent clients until it runs out or
    ``seconds`` pass."""
    latencies: list[float] = []
    errors = 0
    deadline = time.perf_counter() + seconds

    async def client(http: aiohttp.ClientSession) -> None:
        nonlocal errors
        for drifter, payload in work:  # one event loop: the clients share the iterator safely
            if time.perf_counter() >= deadline:
                return
            headers = {"Content-Type": "application/json", "Authorization": f"Bearer {keys[drifter]}"}
            t0 = time.perf_counter()
            try:
                async with http.post(f"{base}/drifters/{drifter}/logs", data=payload, headers=headers) as r:
                    await r.read()
                    ok = r.status == 201
            except (aiohttp.ClientError, TimeoutError):
                ok = False
            latencies.append(time.perf_counter() - t0)
            errors += not ok

    # aiohttp (C HTTP parser): the load generator shares the machine's cores with the server, so
    # the cheaper its requests, the more of the machine measures the service. force_close: a
    # connection per upload, as a drifter that surfaces, posts its log and goes under again
    connector = aiohttp.TCPConnector(limit=clients, force_close=True)
    async with aiohttp.ClientSession(connector=connector, timeout=aiohttp.ClientTimeout(total=60.0)) as http:
        t0 = time.perf_counter()
        await asyncio.gather(*(client(http) for _ in range(clients)))
        wall = time.perf_counter() - t0
    lat = np.asarray(latencies) * 1000.0
    done = len(latencies)
    return {
        "uploads_per_s": round((done - errors) / wall, 1) if wall > 0 else 0.0,
        "p50_ms": round(float(np.percentile(lat, 50)), 1) if done else None,
        "p99_ms": round(float(np.percentile(lat, 99)), 1) if done else None,
        "errors": int(errors),
        "uploads": done,
        "seconds": round(wall, 2),
    }


async def sample_rss(service: LocalService, every_s: float, stop: asyncio.Event) -> list[tuple[float, int]]:
    """(seconds since start, resident bytes of the server's processes) every ``every_s``."""
    t0 = time.perf_counter()
    samples = []
    while True:
        samples.append((time.perf_counter() - t0, service.rss_bytes()))
        try:
            await asyncio.wait_for(stop.wait(), every_s)
            return samples
        except TimeoutError:
            pass


def memory_report(samples: list[tuple[float, int]], warmup_s: float) -> dict[str, Any]:
    """Memory figures of a soak: where it starts and ends, and whether it grows once warm (each
    worker process loads the model on its own first upload, so the first ``warmup_s`` seconds
    are left out of the growth and the slope)."""
    t = np.array([s[0] for s in samples])
    mb = np.array([s[1] for s in samples]) / 2**20
    warm = t >= min(warmup_s, t[-1] / 2)
    tw, mw = t[warm], mb[warm]
    fifth = max(len(mw) // 5, 1)
    slope = float(np.polyfit(tw / 60.0, mw, 1)[0]) if len(mw) >= 3 else 0.0
    return {
        "rss_mb_start": round(float(mb[0]), 1),
        "rss_mb_warm": round(float(mw[0]), 1),
        "rss_mb_end": round(float(mb[-1]), 1),
        "rss_mb_max": round(float(mb.max()), 1),
        "rss_growth_mb": round(float(np.median(mw[-fifth:]) - np.median(mw[:fifth])), 1),
        "rss_slope_mb_per_min": round(slope, 2),
        "rss_samples": len(mb),
    }


async def soak(
    service: LocalService, url: str, docs: list[dict[str, Any]], keys: dict[str, str], args: argparse.Namespace
) -> dict[str, Any]:
    stop = asyncio.Event()
    sampler = asyncio.create_task(sample_rss(service, args.sample_every, stop))
    run = uuid.uuid4().hex[:6]
    honest = load(service.base_url, uploads(docs, cycle=True, run=run), keys, args.clients, args.duration)
    if args.misbehave:
        # the misbehaving client runs in a process of its own (as it would on its own host): in
        # this event loop its work would delay the honest clients' and count as their latency
        kinds = tuple(args.misbehave_only)
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            rogue_run = asyncio.get_running_loop().run_in_executor(
                pool, misbehaving.run, service.base_url, keys[ROGUE_DRIFTER], docs[0], MAX_BODY_BYTES,
                args.duration, kinds, args.misbehave_nice,
            )
            result, rogue = await asyncio.gather(honest, rogue_run)
        rogue["kinds"] = list(kinds)
    else:
        result, rogue = await honest, None
    stop.set()
    result.update(memory_report(await sampler, args.warmup))
    result.update(soak_s=result["seconds"], error_rate=round(result["errors"] / max(result["uploads"], 1), 6))
    if rogue is not None:
        result.update(misbehaving=rogue, **honest_outcome(url, run, result))
    return result


def honest_outcome(url: str, run: str, result: dict[str, Any]) -> dict[str, Any]:
    """What became of the honest uploads of a soak beside the misbehaving client: how many of
    them are stored (``lost_logs``: sent but not stored, whatever the answer), their p99 and
    errors under the names of the issue's goal."""
    from sqlalchemy import create_engine, func, select
    from sqlalchemy.pool import NullPool

    from service.storage.tables import Log, LogStatus

    engine = create_engine(url, poolclass=NullPool)
    try:
        with engine.connect() as conn:
            mine = Log.log_id.like(f"bench-{run}-%")
            stored = conn.scalar(select(func.count()).select_from(Log).where(mine)) or 0
            done = conn.scalar(select(func.count()).select_from(Log).where(mine, Log.status == LogStatus.done)) or 0
    finally:
        engine.dispose()
    return {
        "honest_p99_ms": result["p99_ms"], "honest_errors": result["errors"], "honest_uploads": result["uploads"],
        "honest_stored": int(stored), "honest_done": int(done), "lost_logs": int(result["uploads"] - stored),
        "honest_p99_target_ms": HONEST_P99_TARGET_MS,
        "honest_within_target": bool(
            result["p99_ms"] is not None and result["p99_ms"] < HONEST_P99_TARGET_MS
            and result["errors"] == 0 and result["uploads"] == stored
        ),
    }


def backend_cpu_seconds(url: str) -> float | None:
    """CPU seconds used so far by the PostgreSQL backends serving database ``url`` (the server
    runs on this machine: its processes are in /proc); ``None`` for SQLite or when unreadable.
    Backends live as long as the pooled connections, so the difference over a run is the
    database's share of the machine."""
    if not url.startswith("postgresql"):
        return None
    from sqlalchemy import create_engine, make_url, text
    from sqlalchemy.pool import NullPool

    name = make_url(url).database
    engine = create_engine(url, poolclass=NullPool)
    try:
        with engine.connect() as conn:
            pids = conn.execute(
                text("SELECT pid FROM pg_stat_activity WHERE datname = :d AND pid <> pg_backend_pid()"), {"d": name}
            ).scalars().all()
    finally:
        engine.dispose()
    times = [process_cpu_seconds(pid) for pid in pids]
    return None if None in times else sum(t for t in times if t is not None)


def run_one(kind: str, args: argparse.Namespace, model_dir: Path, docs: list[dict[str, Any]]) -> dict[str, Any]:
    server_url = args.pg_url if kind == "postgresql" else None
    workers = args.workers or DEFAULT_WORKERS[kind]
    with (
        tempfile.TemporaryDirectory(prefix=f"driftloc-bench-{kind}-") as tmp,
        scratch_database(server_url, Path(tmp)) as url,
    ):
        keys = prepare(url, model_dir)
        one, every, localize_ms = localize_rates(model_dir, docs)
        env = {
            **os.environ,
            "DRIFTLOC_DATABASE_URL": url,
            "DRIFTLOC_MODEL_DIR": str(model_dir.parent),
            "DRIFTLOC_BOOTSTRAP_SAMPLE": "false",
            "DRIFTLOC_BOOTSTRAP_ADMIN_KEY": "false",
            # 50 keys stand for a fleet whose day is compressed into minutes: no per-key upload rate
            "DRIFTLOC_UPLOAD_BURST": "0",
        }
        with running_service(env, workers=workers, timeout_s=READY_TIMEOUT_S) as service:
            assert urlsplit(service.base_url).hostname == "127.0.0.1"  # loopback only
            # not counted: connection set-up and each worker's first requests
            asyncio.run(load(service.base_url, uploads(docs[: args.clients]), keys, args.clients, 30.0))
            alone = None
            if args.soak and args.misbehave:  # the same honest load without the misbehaving client, first
                alone_cpu0 = service.cpu_seconds()
                alone = asyncio.run(load(service.base_url, uploads(docs, cycle=True), keys, args.clients, args.duration))
                alone["server_cpu_s"] = round(service.cpu_seconds() - alone_cpu0, 2)
            server0, client0, db0 = service.cpu_seconds(), time.process_time(), backend_cpu_seconds(url)
            with ConnectionSampler(service) as connections:
                if args.soak:
                    result = asyncio.run(soak(service, url, docs, keys, args))
                else:
                    timed = uploads(docs[args.clients :])
                    result = asyncio.run(load(service.base_url, timed, keys, args.clients, args.cap))
            server_cpu, client_cpu = service.cpu_seconds() - server0, time.process_time() - client0
            db1 = backend_cpu_seconds(url)
    done = max(result["uploads"], 1)
    server_ms = round(1000 * server_cpu / done, 1)
    result = {"server_cpu_ms_per_upload": server_ms, **result}  # the figure this benchmark leads with
    result["client_cpu_ms_per_upload"] = round(1000 * client_cpu / done, 1)
    if db0 is not None and db1 is not None:
        result["database_cpu_ms_per_upload"] = round(1000 * (db1 - db0) / done, 1)
    if alone is not None:  # ratios of one run: the machine's other load cancels out (mostly)
        result["alone"] = alone
        result.update(refusal_cost(server_cpu, result, alone))
        for key in ("p50_ms", "p99_ms"):
            if result[key] and alone[key]:
                result[f"honest_{key.removesuffix('_ms')}_vs_alone"] = round(result[key] / alone[key], 2)
    result.update(
        clients=args.clients, workers=workers, connections_per_worker=connections.mean_per_worker(),
        localize_per_s=round(one, 1), localize_all_cpus_per_s=round(every, 1),
        ratio_vs_localize=round(result["uploads_per_s"] / every, 2),
        steps=STEPS, connection_per_upload=True, server_cpu_ms_target=SERVER_CPU_MS_TARGET,
        server_cpu_within_target=server_ms <= SERVER_CPU_MS_TARGET and result["errors"] == 0,
        localize_cpu_ms=round(localize_ms, 2), server_cpu_vs_localize=round(server_ms / localize_ms, 2),
        server_cpu_vs_localize_target=SERVER_CPU_VS_LOCALIZE_TARGET,
        server_cpu_vs_localize_within_target=server_ms <= SERVER_CPU_VS_LOCALIZE_TARGET * localize_ms
        and result["errors"] == 0,
    )
    return result


#: misbehaving answers that are refusals (the storms' copies are answered 201: uploads)
REFUSED = ("401", "403", "413", "422", "429", "closed")


def refusal_cost(server_cpu_s: float, beside: dict[str, Any], alone: dict[str, Any]) -> dict[str, Any]:
    """The server CPU the misbehaving client's requests cost: the server's CPU beside it less what
    its honest uploads cost at the rate measured alone (server CPU s per honest upload), per
    request of the client; per refused one, also less its storms' new logs (each localized once,
    counted at an honest upload's cost), in ms; and the p99 goal of the issue (beside at most
    :data:`HONEST_P99_VS_ALONE_TARGET` x alone, 0 errors, 0 lost logs)."""
    rogue = beside["misbehaving"]
    refused = sum(n for kind in misbehaving.KINDS for status, n in rogue.get(kind, {}).items() if status in REFUSED)
    storms = rogue.get("duplicate", {}).get("201", 0) / misbehaving.STORM
    per_honest = alone["server_cpu_s"] / max(alone["uploads"], 1)
    extra = max(server_cpu_s - per_honest * beside["uploads"], 0.0)
    refusing = max(extra - per_honest * storms, 0.0)
    ratio = beside["p99_ms"] / alone["p99_ms"] if beside["p99_ms"] and alone["p99_ms"] else None
    return {
        "misbehaving_refused": refused,
        "server_cpu_s_beside": round(server_cpu_s, 2),
        "server_cpu_ms_per_honest_upload_alone": round(1000 * per_honest, 2),
        "server_cpu_ms_per_misbehaving_request": round(1000 * extra / max(rogue["requests"], 1), 3),
        "server_cpu_ms_per_refused_request": round(1000 * refusing / max(refused, 1), 3),
        "misbehaving_storm_logs": round(storms),
        "honest_p99_vs_alone_target": HONEST_P99_VS_ALONE_TARGET,
        "honest_p99_vs_alone_within_target": bool(
            ratio is not None and ratio <= HONEST_P99_VS_ALONE_TARGET
            and beside["errors"] == 0 and beside.get("lost_logs") == 0
        ),
    }


def describe(kind: str, r: dict[str, Any], args: argparse.Namespace) -> str:
    line = (
        f"{kind:>10}: server CPU {r['server_cpu_ms_per_upload']} ms per {r['steps']}-step upload "
        f"(goal <= {r['server_cpu_ms_target']:g} ms: {'met' if r['server_cpu_within_target'] else 'missed'}); "
        f"{r['uploads']} uploads in {r['seconds']} s, {r['uploads_per_s']} uploads/s, "
        f"p50 {r['p50_ms']} ms, p99 {r['p99_ms']} ms, {r['errors']} errors ({r['clients']} clients, a connection "
        f"per upload, {r['workers']} workers); client CPU {r['client_cpu_ms_per_upload']} ms per upload; "
        f"one localization {r['localize_cpu_ms']} ms of CPU, the upload {r['server_cpu_vs_localize']}x that "
        f"(goal <= {r['server_cpu_vs_localize_target']:g}x: "
        f"{'met' if r['server_cpu_vs_localize_within_target'] else 'missed'})"
    )
    if "database_cpu_ms_per_upload" in r:
        line += f", database {r['database_cpu_ms_per_upload']} ms"
    line += (
        f"; client connections per worker {r['connections_per_worker']}; machine speed before the run: "
        f"{r['localize_per_s']} localizations/s in one thread, {r['localize_all_cpus_per_s']} on all CPUs "
        f"(uploads/s {r['ratio_vs_localize']}x that)"
    )
    if "misbehaving" in r:
        line += (
            f"; beside a misbehaving client ({r['misbehaving']['requests']} requests): honest p99 {r['honest_p99_ms']} ms "
            f"(goal < {r['honest_p99_target_ms']:g}), {r['honest_errors']} errors, {r['lost_logs']} lost logs "
            f"({'met' if r['honest_within_target'] else 'missed'})"
        )
    if "alone" in r:
        a = r["alone"]
        line += (
            f"; the same honest load alone just before: {a['uploads']} uploads, p50 {a['p50_ms']} ms, p99 "
            f"{a['p99_ms']} ms, {a['errors']} errors (with/alone: p50 x{r.get('honest_p50_vs_alone')}, "
            f"p99 x{r.get('honest_p99_vs_alone')}, goal <= x{r['honest_p99_vs_alone_target']:g}: "
            f"{'met' if r['honest_p99_vs_alone_within_target'] else 'missed'}); the misbehaving client's "
            f"{r['misbehaving']['requests']} requests ({r['misbehaving_refused']} refused; its own CPU "
            f"{r['misbehaving']['cpu_s']} s at nice {args.misbehave_nice}) cost the server "
            f"{r['server_cpu_ms_per_misbehaving_request']} ms each, {r['server_cpu_ms_per_refused_request']} ms per "
            f"refused one (server CPU beside it less its honest uploads at "
            f"{r['server_cpu_ms_per_honest_upload_alone']} ms each)"
        )
    if args.soak:
        line += (
            f"; server RSS {r['rss_mb_start']} MB, warm {r['rss_mb_warm']} -> {r['rss_mb_end']} MB (max {r['rss_mb_max']}, "
            f"growth {r['rss_growth_mb']} MB, slope {r['rss_slope_mb_per_min']} MB/min, "
            f"{r['rss_samples']} samples)"
        )
    return line


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small run, < 60 s in all")
    p.add_argument("--uploads", type=int, help="logs per database (default 2000, quick 300)")
    p.add_argument("--clients", type=int, default=16, help="concurrent clients")
    p.add_argument(
        "--workers", type=int, help="uvicorn worker processes on every database (default: 1 on SQLite, 2 on PostgreSQL)"
    )
    p.add_argument("--db", default="sqlite,postgresql", help="databases to run, comma separated")
    p.add_argument(
        "--pg-url",
        default=os.environ.get("DRIFTLOC_TEST_DATABASE_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"),
    )
    p.add_argument("--cap", type=float, help="seconds per database at most (default 60, quick 10)")
    p.add_argument("--soak", action="store_true", help="upload without pause for --duration s, sampling memory")
    p.add_argument("--duration", type=float, default=300.0, help="soak seconds per database (300)")
    p.add_argument("--sample-every", type=float, default=5.0, help="seconds between memory samples (5)")
    p.add_argument("--warmup", type=float, default=60.0, help="soak seconds left out of the memory growth (60)")
    p.add_argument(
        "--misbehave", action="store_true",
        help="soak: a misbehaving client beside the honest drifters (bench/misbehaving.py)",
    )
    p.add_argument(
        "--misbehave-only", type=lambda v: [k.strip() for k in v.split(",") if k.strip()],
        default=list(misbehaving.KINDS),
        help=f"soak --misbehave: only these misbehaviours, comma separated ({','.join(misbehaving.KINDS)}; default all)",
    )
    p.add_argument(
        "--misbehave-nice", type=int, default=19,
        help="soak --misbehave: the misbehaving client's CPU priority (19: the lowest, so that on a shared "
        "machine the figure is the server's cost of refusing it)",
    )
    args = p.parse_args()
    if unknown := set(args.misbehave_only) - set(misbehaving.KINDS):
        p.error(f"--misbehave-only: unknown {sorted(unknown)}; choose from {','.join(misbehaving.KINDS)}")
    n = args.uploads or (300 if args.quick else 2000)
    args.cap = args.cap or (10.0 if args.quick else 60.0)

    from service.storage.sample import ensure_sample_model

    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="driftloc-bench-models-") as models:
        model_dir = ensure_sample_model(Path(models))
        docs = simulate(model_dir, 500 if args.soak else n + args.clients)  # a soak cycles through them
        for kind in [k.strip() for k in args.db.split(",") if k.strip()]:
            results[kind] = run_one(kind, args, model_dir, docs)
            print(describe(kind, results[kind], args), flush=True)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
