"""Fixtures of the service tests: one migrated database per test run (SQLite, or PostgreSQL
with ``DRIFTLOC_TEST_DATABASE_URL``), the shipped sample's model, the app and an httpx client
talking to it in process (ASGI)."""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import AbstractContextManager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI

from driftloc.log import CompassLog
from driftloc.model import Model, load_model
from service.api.app import create_app
from service.services import Services, make_services
from service.settings import Settings
from service.storage.engine import make_engine
from service.storage.keys import create_key
from service.storage.migrate import upgrade
from service.storage.sample import ensure_sample_model, register_sample
from service.storage.tables import ModelRecord
from tests.support.localserver import scratch_database
from tests.support.simlogs import simulated_log

#: selects PostgreSQL (a server URL; each run creates and drops its own database)
TEST_URL_ENV = "DRIFTLOC_TEST_DATABASE_URL"
#: a start time inside the sample model's valid window (2024-10-17T01:00Z .. +24 h)
SAMPLE_START = datetime(2024, 10, 17, 6, 0, tzinfo=UTC)


@pytest.fixture
def new_database(tmp_path: Path) -> Callable[[], AbstractContextManager[str]]:
    """``with new_database() as url``: an empty database of the selected backend."""
    return lambda: scratch_database(os.environ.get(TEST_URL_ENV), tmp_path)


@pytest.fixture(scope="session")
def migrated_template(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A scratch database of the selected backend migrated to the newest schema once per test
    session (per xdist worker): the template of :func:`migrated_database`."""
    with scratch_database(os.environ.get(TEST_URL_ENV), tmp_path_factory.mktemp("template")) as url:
        engine = make_engine(url, pool_size=1)
        upgrade(engine)
        engine.dispose()
        yield url


@pytest.fixture
def migrated_database(migrated_template: str, tmp_path: Path) -> Iterator[str]:
    """A new database at the newest schema, empty: a copy of :func:`migrated_template` (Alembic
    runs once per session; the migrations themselves are tested from an empty database in
    test_service_migrations.py)."""
    with scratch_database(os.environ.get(TEST_URL_ENV), tmp_path, template=migrated_template) as url:
        yield url


@pytest.fixture(scope="session")
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture(scope="session")
def service_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("service")


@pytest.fixture(scope="session")
def database_url(service_dir: Path) -> Iterator[str]:
    with scratch_database(os.environ.get(TEST_URL_ENV), service_dir) as url:
        engine = make_engine(url, pool_size=1)
        upgrade(engine)
        engine.dispose()
        yield url


@pytest.fixture(scope="session")
def settings(database_url: str, service_dir: Path) -> Settings:
    return Settings(
        database_url=database_url, model_dir=service_dir / "models", max_body_bytes=200_000,
        max_log_steps=5_000, inflight_wait_s=10.0, api_key_cache_s=0.0,
        # the suite's one client address sends hundreds of 401s on purpose (test_service_dos.py
        # tests the limit on an app of its own)
        max_auth_failures=1_000_000, _env_file=None,
    )


@pytest.fixture(scope="session")
def app(settings: Settings) -> Iterator[FastAPI]:
    app = create_app(settings)
    services = app.state.services
    with services.sessions() as session:
        register_sample(session, services.registry)
    yield app
    services.engine.dispose()


@pytest.fixture(scope="session")
def sample_model(app: FastAPI) -> Model:
    """The registered sample model, loaded independently of the service."""
    services = app.state.services
    with services.sessions() as session:
        (record,) = services.registry.active(session)
    return load_model(record.artifact_path)


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


@pytest.fixture
def bearer_header() -> Callable[[str], dict[str, str]]:
    """``bearer_header(key)``: ``{"Authorization": "Bearer <key>"}``."""
    return bearer


@pytest.fixture(scope="session")
def api_keys(app: FastAPI) -> dict[str, str]:
    """One admin and one operator key (``api_keys["admin"]``, ``api_keys["operator"]``)."""
    with app.state.services.sessions() as session:
        return {role: create_key(session, role, name=f"tests: {role}").key for role in ("admin", "operator")}


@pytest.fixture
def drifter_key(app: FastAPI) -> Callable[[str], str]:
    """``drifter_key(drifter_id)``: a new drifter key for that drifter."""

    def _make(drifter_id: str) -> str:
        with app.state.services.sessions() as session:
            return create_key(session, "drifter", drifter_id=drifter_id).key

    return _make


@pytest.fixture
def auth(api_keys: dict[str, str], drifter_key: Callable[[str], str]) -> Callable[..., dict[str, str]]:
    """``auth("operator")``, ``auth("drifter", drifter_id)``: the Authorization header of a key."""

    def _headers(role: str, drifter_id: str | None = None) -> dict[str, str]:
        return bearer(drifter_key(drifter_id) if role == "drifter" else api_keys[role])

    return _headers


def _asgi_client(app: FastAPI, key: str | None = None) -> httpx.AsyncClient:
    transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
    return httpx.AsyncClient(transport=transport, base_url="http://service.test", headers=bearer(key) if key else None)


@pytest.fixture
def asgi_client() -> Callable[..., httpx.AsyncClient]:
    """``asgi_client(app, key=None)``: an httpx client of ``app`` in process, sending ``key``
    (if any) as the bearer token (use it as ``async with``)."""
    return _asgi_client


@pytest.fixture
async def client(app: FastAPI, api_keys: dict[str, str]) -> AsyncIterator[httpx.AsyncClient]:
    """A client with the admin key (override per request with ``headers=auth(...)``)."""
    async with _asgi_client(app, api_keys["admin"]) as c:
        yield c


@pytest.fixture
async def anon_client(app: FastAPI) -> AsyncIterator[httpx.AsyncClient]:
    """A client sending no key."""
    async with _asgi_client(app) as c:
        yield c


@pytest.fixture
def drifter_id() -> str:
    """A drifter id no other test uses (tests share one database)."""
    return f"d-{uuid.uuid4().hex[:10]}"


@pytest.fixture(scope="session")
def make_log(sample_model: Model) -> Callable[..., CompassLog]:
    """Simulated logs on the sample model: ``make_log(seed, steps=100, **overrides)``."""

    def _make(seed: int = 0, steps: int = 100, **overrides: Any) -> CompassLog:
        return simulated_log(sample_model, seed, steps, SAMPLE_START, **overrides)

    return _make


@pytest.fixture
def own_app(settings: Settings) -> Iterator[Callable[..., FastAPI]]:
    """``own_app(**changes)``: an app of its own on the test database with ``settings`` changed
    (its own key caches, limits and failure counts), disposed of afterwards."""
    made: list[FastAPI] = []

    def _make(**changes: Any) -> FastAPI:
        app = create_app(settings.model_copy(update=changes))
        made.append(app)
        return app

    yield _make
    for app in made:
        app.state.services.engine.dispose()


@pytest.fixture
def fresh_services(migrated_database: str, tmp_path: Path) -> Iterator[Services]:
    """The service objects on a new, migrated, empty database of the selected backend (for tests
    that must own every job and model), with model and forecast directories under ``tmp_path``."""
    services = make_services(Settings(
        database_url=migrated_database, model_dir=tmp_path / "models", forecast_dir=tmp_path / "forecasts",
        db_pool_size=4, _env_file=None,
    ))
    (tmp_path / "forecasts").mkdir()
    try:
        yield services
    finally:
        services.engine.dispose()


@pytest.fixture
def registered_sample(app: FastAPI, fresh_services: Services) -> ModelRecord:
    """The sample's model (built once for the test session) registered in the fresh database:
    copied into its model directory first, as models register from their directory only."""
    built = ensure_sample_model(app.state.services.settings.model_dir)
    artifact = fresh_services.settings.model_dir / built.name
    shutil.copytree(built, artifact)
    with fresh_services.sessions() as s:
        record, _ = fresh_services.registry.register(s, str(artifact))
    return record


#: with ``DRIFTLOC_TEST_DATABASE_ONLY=1`` (``.ci/run``'s second pass, on PostgreSQL) only the tests
#: that reach the database under test run: those whose fixtures include a scratch database, and
#: those of the modules that make one themselves; the others run the same on any database and
#: ran in the first pass
DATABASE_ONLY_ENV = "DRIFTLOC_TEST_DATABASE_ONLY"
_DATABASE_FIXTURES = frozenset({"new_database", "database_url", "migrated_database"})
_DATABASE_MARKS = (TEST_URL_ENV, "scratch_database(")


def _reaches_the_database(item: pytest.Item, sources: dict[str, str]) -> bool:
    if _DATABASE_FIXTURES.intersection(getattr(item, "fixturenames", ())):
        return True
    path = str(item.path)
    if path not in sources:
        sources[path] = Path(path).read_text(encoding="utf-8")
    return any(mark in sources[path] for mark in _DATABASE_MARKS)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get(DATABASE_ONLY_ENV) != "1":
        return
    sources: dict[str, str] = {}
    keep: list[pytest.Item] = []
    skipped: list[pytest.Item] = []
    for item in items:
        (keep if _reaches_the_database(item, sources) else skipped).append(item)
    if skipped:
        config.hook.pytest_deselected(items=skipped)
        items[:] = keep
