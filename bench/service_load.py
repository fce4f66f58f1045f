"""Benchmark: log uploads against the running fleet service, on SQLite and on PostgreSQL.

Usage: ``python bench/service_load.py [--quick] [--uploads N] [--clients C] [--workers W]
[--db sqlite,postgresql] [--pg-url URL]``

For each database the script creates a fresh database (a temp SQLite file, or a uniquely named
PostgreSQL database dropped afterwards), migrates it, registers the shipped sample's model (built
once into a temp directory), starts ``driftloc-service serve`` as a uvicorn subprocess on
127.0.0.1 at a free port and waits for ``/readyz``. C concurrent clients (one asyncio loop,
httpx, keep-alive) then post N distinct simulated 100-step logs (``driftloc.simulate``: the
sample model's own chain, start 2024-10-17T06:00Z) spread over 50 drifters; every answer other
than 201 counts as an error. A time cap bounds each run. Prints one line per database, then as
its LAST line one JSON object::

    {"sqlite": {"uploads_per_s", "p50_ms", "p99_ms", "errors", "uploads", "clients",
                "workers", "seconds", "server_cpu_ms_per_upload", "client_cpu_ms_per_upload"},
     "postgresql": {...}}

Latency is measured at the client, from sending the request to reading the whole response.
Clients and server share the machine; the CPU time the server processes (all workers) and the
client spent per upload shows what the figures would be without other load: on C idle cores the
ceiling is about ``C * 1000 / (server + client CPU ms)`` uploads/s. Target: >= 200 uploads/s
and p99 < 250 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import tempfile
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path

import httpx
import numpy as np

from service.localserver import running_service, scratch_database

START = datetime(2024, 10, 17, 6, 0, tzinfo=UTC)
DRIFTERS = 50
STEPS = 100


def make_bodies(model_dir: Path, n: int, seed: int = 0) -> list[tuple[str, bytes]]:
    """N distinct simulated logs as (drifter id, JSON body)."""
    from driftloc.model import load_model
    from driftloc.simulate import simulate_chain

    model = load_model(model_dir)
    rng = np.random.default_rng(seed)
    run = uuid.uuid4().hex[:6]
    out = []
    for i in range(n):
        sim = simulate_chain(model.chain, int(rng.integers(model.chain.n)), STEPS, rng,
                             start_time=START)
        log = sim.to_log(f"bench-{run}-{i}")
        out.append((f"drifter-{i % DRIFTERS}", log.model_dump_json().encode()))
    return out


def prepare(url: str, model_dir: Path) -> None:
    """Migrate the database and register the model (what ``driftloc-service migrate`` and
    ``driftloc-service register`` do)."""
    from service.db import make_engine, make_sessionmaker
    from service.migrate import upgrade
    from service.registry import ModelCache, ModelRegistry

    engine = make_engine(url, pool_size=1)
    try:
        upgrade(engine)
        with make_sessionmaker(engine)() as session:
            ModelRegistry(model_dir.parent, ModelCache(1)).register(session, str(model_dir))
    finally:
        engine.dispose()


async def load(base: str, bodies: list[tuple[str, bytes]], clients: int,
               cap_s: float) -> dict[str, float]:
    queue: asyncio.Queue[tuple[str, bytes]] = asyncio.Queue()
    for item in bodies:
        queue.put_nowait(item)
    latencies: list[float] = []
    errors = 0
    deadline = time.perf_counter() + cap_s
    headers = {"Content-Type": "application/json"}
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)

    async def client(http: httpx.AsyncClient) -> None:
        nonlocal errors
        while time.perf_counter() < deadline:
            try:
                drifter, payload = queue.get_nowait()
            except asyncio.QueueEmpty:
                return
            t0 = time.perf_counter()
            try:
                r = await http.post(f"/drifters/{drifter}/logs", content=payload,
                                    headers=headers)
                ok = r.status_code == 201
            except httpx.HTTPError:
                ok = False
            latencies.append(time.perf_counter() - t0)
            errors += not ok

    async with httpx.AsyncClient(base_url=base, limits=limits, timeout=60.0) as http:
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


def run_one(kind: str, args: argparse.Namespace, model_dir: Path,
            warm: list[tuple[str, bytes]], timed: list[tuple[str, bytes]]) -> dict[str, float]:
    server_url = args.pg_url if kind == "postgresql" else None
    with tempfile.TemporaryDirectory(prefix=f"driftloc-bench-{kind}-") as tmp, \
            scratch_database(server_url, Path(tmp)) as url:
        prepare(url, model_dir)
        env = {**os.environ, "DRIFTLOC_DATABASE_URL": url,
               "DRIFTLOC_MODEL_DIR": str(model_dir.parent), "DRIFTLOC_BOOTSTRAP_SAMPLE": "false"}
        with running_service(env, workers=args.workers) as service:
            # not counted: connection set-up and each worker's first requests
            asyncio.run(load(service.base_url, warm, args.clients, 30.0))
            server0, client0 = service.cpu_seconds(), time.process_time()
            result = asyncio.run(load(service.base_url, timed, args.clients, args.cap))
            server_cpu, client_cpu = service.cpu_seconds() - server0, time.process_time() - client0
    done = max(result["uploads"], 1)
    result.update(server_cpu_ms_per_upload=round(1000 * server_cpu / done, 1),
                  client_cpu_ms_per_upload=round(1000 * client_cpu / done, 1))
    result.update(clients=args.clients, workers=args.workers)
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small run, < 60 s in all")
    p.add_argument("--uploads", type=int, help="logs per database (default 2000, quick 300)")
    p.add_argument("--clients", type=int, default=16, help="concurrent clients")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="uvicorn worker processes (default: one per CPU)")
    p.add_argument("--db", default="sqlite,postgresql", help="databases to run, comma separated")
    p.add_argument("--pg-url", default=os.environ.get(
        "DRIFTLOC_TEST_DATABASE_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"))
    p.add_argument("--cap", type=float, help="seconds per database at most (default 60, quick 10)")
    args = p.parse_args()
    n = args.uploads or (300 if args.quick else 2000)
    args.cap = args.cap or (10.0 if args.quick else 60.0)

    from service.sample import ensure_sample_model

    results: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="driftloc-bench-models-") as models:
        model_dir = ensure_sample_model(Path(models))
        for kind in [k.strip() for k in args.db.split(",") if k.strip()]:
            bodies = make_bodies(model_dir, n + args.clients)  # new log ids for each database
            warm, timed = bodies[: args.clients], bodies[args.clients :]
            results[kind] = run_one(kind, args, model_dir, warm, timed)
            r = results[kind]
            print(f"{kind:>10}: {r['uploads']} uploads in {r['seconds']} s, "
                  f"{r['uploads_per_s']} uploads/s, p50 {r['p50_ms']} ms, p99 {r['p99_ms']} ms, "
                  f"{r['errors']} errors ({args.clients} clients, {args.workers} workers); "
                  f"CPU per upload: server {r['server_cpu_ms_per_upload']} ms, "
                  f"client {r['client_cpu_ms_per_upload']} ms", flush=True)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
