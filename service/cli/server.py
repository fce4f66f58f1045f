"""``driftloc-service serve | migrate | register | openapi``: run the HTTP API (uvicorn), migrate
the database, register a built model, write the OpenAPI document."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys

from service.cli.bootstrap import bootstrap, migrate, registry_of
from service.errors import ServiceError
from service.settings import Settings, get_settings, retired_variables
from service.storage.engine import make_engine, make_sessionmaker
from service.storage.reachable import check_connection

log = logging.getLogger("service.cli")


def serve_workers(settings: Settings, asked: int | None) -> int:
    """The uvicorn worker processes ``serve`` runs: ``asked`` (``--workers``) or
    :attr:`Settings.workers`; on SQLite always 1, with a warning when more were asked for (one
    process writes to an SQLite file best: several would only queue at its one write lock)."""
    workers = asked or settings.workers
    if settings.is_sqlite and workers > 1:
        log.warning(
            "SQLite is served by one process: running 1 worker, not %d. For more workers use "
            "PostgreSQL (DRIFTLOC_DATABASE_URL=postgresql+psycopg://...) and put several `serve` "
            "processes or replicas behind a reverse proxy (docs/operations.md)", workers,
        )
        return 1
    return workers


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    settings = get_settings()
    for warning in retired_variables():
        log.warning("%s", warning)
    check_connection(settings.database_url)  # one clear line, not a traceback per worker
    bootstrap(settings)
    workers = serve_workers(settings, args.workers)
    os.environ["DRIFTLOC_WORKERS"] = str(workers)  # the worker processes share the CPUs by it
    uvicorn.run(
        "service.api.app:create_app", factory=True, host=args.host, port=args.port,
        workers=workers, access_log=not args.no_access_log,
        log_level=args.log_level, timeout_worker_healthcheck=settings.worker_healthcheck_s,
        proxy_headers=True, forwarded_allow_ips=args.forwarded_allow_ips,
    )
    return 0


def cmd_migrate(args: argparse.Namespace) -> int:
    settings = get_settings()
    check_connection(settings.database_url)
    migrate(settings, sample=args.sample)
    return 0


def cmd_register(args: argparse.Namespace) -> int:
    from service.schemas import ModelOut

    settings = get_settings()
    engine = make_engine(settings.database_url, pool_size=1)
    registry = registry_of(settings)
    try:
        with make_sessionmaker(engine)() as session:
            record, created = registry.register(session, args.path)
            out = ModelOut.from_row(record, loaded=True)
    except ServiceError as exc:
        print(f"driftloc-service: {exc.detail}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    print(json.dumps({"created": created, **out.model_dump(mode="json")}, indent=2))
    return 0


def cmd_openapi(args: argparse.Namespace) -> int:
    from pathlib import Path

    from service.api.app import create_app
    from service.api.openapi import SPEC_PATH, is_current, write_spec

    app = create_app(Settings(database_url="sqlite://"))
    path = Path(args.output) if args.output else SPEC_PATH
    if args.check:
        if is_current(app, path):
            return 0
        print(f"{path} is stale: run `driftloc-service openapi`", file=sys.stderr)
        return 1
    print(write_spec(app, path))
    return 0


def add_server_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``serve``, ``migrate``, ``register`` and ``openapi`` to ``driftloc-service``."""
    s = sub.add_parser("serve", help="run the HTTP API (uvicorn)")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--workers", type=int, default=None,
                   help="worker processes (default DRIFTLOC_WORKERS, 1; always 1 on SQLite)")
    s.add_argument("--log-level", default="info")
    s.add_argument("--no-access-log", action="store_true")
    s.add_argument("--forwarded-allow-ips", default=None, metavar="IPS",
                   help="comma-separated addresses or networks of the reverse proxies whose "
                   "X-Forwarded-For and X-Forwarded-Proto are trusted (uvicorn's; '*' trusts any "
                   "peer); default FORWARDED_ALLOW_IPS, else 127.0.0.1,::1")
    s.set_defaults(func=cmd_serve)
    m = sub.add_parser("migrate", help="create or update the database schema (Alembic)")
    m.add_argument("--sample", action="store_true",
                   help="also build and register the shipped sample model if no model is "
                   "registered")
    m.set_defaults(func=cmd_migrate)
    r = sub.add_parser("register", help="register a built model artifact (verified)")
    r.add_argument("path", help="model directory (absolute or relative to DRIFTLOC_MODEL_DIR)")
    r.set_defaults(func=cmd_register)
    o = sub.add_parser("openapi", help="write openapi/openapi.json from the app")
    o.add_argument("--check", action="store_true", help="only check that the file is current")
    o.add_argument("--output", help="where to write (default openapi/openapi.json)")
    o.set_defaults(func=cmd_openapi)
