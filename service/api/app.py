"""The FastAPI application factory: middlewares, routes, problem details, the dashboard, the
OpenAPI document, and the recovery sweep for the life of the app."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import anyio
from fastapi import FastAPI

import driftloc
from service.api import docs, problems
from service.api.auth import AuthMiddleware
from service.api.bodylimit import BodyLimitMiddleware
from service.api.deps import check_policies
from service.api.inflight import InFlightLimitMiddleware
from service.api.openapi import install_openapi
from service.api.ratelimit import FailureLimiter
from service.api.routes import drifters, failed, forwarding, health, jobs, logs, models, prediction, rejected
from service.dashboard import routes as dashboard
from service.forwarding.config import destinations
from service.ingest.recovery import RecoveryLoop
from service.services import make_services
from service.settings import Settings, get_settings

log = logging.getLogger(__name__)

DESCRIPTION = """Fleet service of driftloc: drifters post compass logs when they surface, the
service localizes them on the matching ocean-current model and keeps their tracks. Errors are
RFC 9457 problem details (`application/problem+json`)."""


def create_app(settings: Settings | None = None) -> FastAPI:
    """A new app (own engine, model cache and worker limit) for ``settings`` (default: the
    environment; uvicorn calls it so as the factory of each ``serve`` worker). The schema must
    exist already: run the migrations first."""
    settings = settings or get_settings()
    destinations(settings)  # a bad forwarding configuration stops here, naming the problem
    services = make_services(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        def warm() -> None:
            with services.readers() as session:
                n = services.registry.warm(session)
            log.info("loaded %d model(s) into the cache", n)

        try:
            await anyio.to_thread.run_sync(warm)
        except Exception:  # readiness reports it; the process still serves /healthz
            log.exception("could not preload models")
        interval = services.settings.recovery_interval_s
        recovery = (
            RecoveryLoop(services.sessions, services.registry, services.ingest_options, interval).start()
            if interval > 0 else None
        )
        yield
        if recovery is not None:
            recovery.close()
        services.engine.dispose()

    app = FastAPI(
        title="driftloc fleet service",
        version=driftloc.__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # service.api.docs serves them with vendored assets
        redoc_url=None,
    )
    app.state.services = services
    problems.install(app)
    app.add_middleware(BodyLimitMiddleware, max_bytes=services.settings.max_body_bytes)
    # outermost: a request without a valid key is refused before its body is looked at
    failures = FailureLimiter(services.settings.max_auth_failures, services.settings.auth_failure_window_s)
    app.add_middleware(
        AuthMiddleware, authenticate=services.keys.authenticate, cached=services.keys.cached, failures=failures
    )
    # outermost of all: past the bound a request costs neither a key lookup nor its body
    app.add_middleware(InFlightLimitMiddleware, limit=services.settings.max_requests_in_flight)
    for module in (logs, failed, rejected, drifters, prediction, models, jobs, forwarding, health):
        app.include_router(module.router)
    dashboard.install(app)
    docs.install(app)
    check_policies(app)
    install_openapi(app)
    return app
