"""FastAPI dependencies: the per-app service objects, a database session per request, and the
access-control seam."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Annotated

from anyio import CapacityLimiter
from fastapi import Depends, Request
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from service.ingest import IngestOptions
from service.registry import ModelRegistry
from service.settings import Settings


@dataclass(frozen=True, eq=False)
class Services:
    """Everything a request may need, created once per app by :func:`service.app.create_app`."""

    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    registry: ModelRegistry
    limiter: CapacityLimiter  #: bounds the worker threads running ingest
    ingest_options: IngestOptions


def get_services(request: Request) -> Services:
    return request.app.state.services  # type: ignore[no-any-return]


ServicesDep = Annotated[Services, Depends(get_services)]


def get_session(services: ServicesDep) -> Iterator[Session]:
    with services.sessions() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session)]


@dataclass(frozen=True)
class Principal:
    """Who is calling. Until API keys exist (issue 6) every caller is anonymous and allowed."""

    role: str = "anonymous"
    drifter_id: str | None = None


def get_principal(request: Request) -> Principal:
    """Seam for authentication: issue 6 reads ``Authorization: Bearer`` here."""
    return Principal()


def require(*roles: str) -> Callable[..., Principal]:
    """Dependency factory for authorization by role (a no-op until API keys exist)."""

    def _check(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
        return principal

    _check.__name__ = f"require_{'_'.join(roles) or 'any'}"
    return _check
