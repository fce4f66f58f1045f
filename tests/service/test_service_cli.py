"""``driftloc-service``: a new user's first ``serve`` migrates SQLite, builds and registers the
sample model, and accepts a log; ``migrate`` and ``openapi --check`` work."""

from __future__ import annotations

import json
import os
from pathlib import Path

import httpx
import pytest
from sqlalchemy import inspect

from service.cli import server
from service.cli.main import main
from service.errors import Unauthorized
from service.storage.engine import make_engine, make_sessionmaker
from tests.support.localserver import running_service


def test_first_serve_on_sqlite_bootstraps_and_accepts_a_log(tmp_path: Path, make_log, monkeypatch, capsys, asgi_client):
    """The first start as a real process (uvicorn and its worker, the key file, the logs on
    stderr); the next start runs serve's main in this process, uvicorn replaced by the app it
    would serve."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("DRIFTLOC_")}
    env.update(DRIFTLOC_DATABASE_URL=f"sqlite:///{tmp_path / 'fleet.db'}",
               DRIFTLOC_MODEL_DIR=str(tmp_path / "models"))
    with running_service(env, cwd=tmp_path) as service:
        base = service.base_url
        key = service.bootstrap_key()  # the first start wrote one admin key to a file it named
        assert key, service.stderr()
        assert key not in service.stderr() and key.split("_", 2)[2] not in service.stderr()  # not in the logs
        key_file = tmp_path / "driftloc-admin.key"
        assert key_file.read_text().strip() == key and key_file.stat().st_mode & 0o777 == 0o600
        log = make_log(80, steps=10)
        assert httpx.post(f"{base}/drifters/first/logs", json=log.model_dump(mode="json"), timeout=30).status_code == 401
        headers = {"Authorization": f"Bearer {key}"}
        r = httpx.post(f"{base}/drifters/first/logs", json=log.model_dump(mode="json"), headers=headers, timeout=30)
        assert r.status_code == 201, r.text
        r = httpx.get(f"{base}{r.json()['track_url']}", headers=headers, timeout=30)
        assert len(r.json()["geometry"]["coordinates"]) == 11
    assert any((tmp_path / "models").iterdir())  # the sample model was built there
    written = key_file.stat().st_mtime_ns

    import anyio
    import uvicorn

    from service.api.app import create_app
    from service.settings import get_settings

    for name in [k for k in os.environ if k.startswith("DRIFTLOC_")]:
        monkeypatch.delenv(name)
    for name, value in env.items():
        if name.startswith("DRIFTLOC_"):
            monkeypatch.setenv(name, value)
    monkeypatch.setenv("DRIFTLOC_WORKERS", "1")  # serve sets it: restored afterwards
    monkeypatch.chdir(tmp_path)
    seen: dict = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kwargs: seen.update(kwargs, app=app))
    capsys.readouterr()
    get_settings.cache_clear()
    try:
        assert main(["serve", "--port", "1"]) == 0  # the next start
        settings = get_settings()
    finally:
        get_settings.cache_clear()
    assert seen["app"] == "service.api.app:create_app"
    assert "admin API key" not in capsys.readouterr().err  # printed once: not at the next start
    assert key_file.stat().st_mtime_ns == written
    app = create_app(settings)

    async def drifters() -> int:
        async with asgi_client(app, key) as again:
            return (await again.get("/drifters")).status_code

    try:
        assert anyio.run(drifters) == 200  # the first start's key still opens the API
    finally:
        app.state.services.engine.dispose()


def test_keys_commands_create_list_and_revoke(new_database, monkeypatch, capsys):
    from service.settings import get_settings
    from service.storage.keys import authenticate

    with new_database() as url:
        monkeypatch.setenv("DRIFTLOC_DATABASE_URL", url)
        get_settings.cache_clear()
        try:
            assert main(["migrate"]) == 0
            assert main(["keys", "create", "--role", "drifter", "--drifter", "d-7", "--name", "buoy 7"]) == 0
            key = capsys.readouterr().out.strip()
            assert key.startswith("dlk_") and "\n" not in key
            assert main(["keys", "create", "--role", "drifter"]) == 1  # a drifter key names its drifter
            assert "--drifter" in capsys.readouterr().err
            assert main(["keys", "create", "--role", "operator", "--drifter", "d-7"]) == 1
            assert main(["keys", "list", "--json"]) == 0
            (row,) = json.loads(capsys.readouterr().out)
            assert (row["role"], row["drifter_id"], row["name"], row["revoked_at"]) == ("drifter", "d-7", "buoy 7", None)
            assert key not in json.dumps(row) and key.split("_")[1] == row["id"]

            engine = make_engine(url, pool_size=1)
            with make_sessionmaker(engine)() as s:
                assert authenticate(s, key).drifter_id == "d-7"
                assert main(["keys", "revoke", row["id"]]) == 0
                with pytest.raises(Unauthorized):
                    authenticate(s, key)
            engine.dispose()
            assert main(["keys", "revoke", "000000000000"]) == 1
            assert main(["keys", "list"]) == 0 and row["id"] not in capsys.readouterr().out
            assert main(["keys", "list", "--all"]) == 0 and row["id"] in capsys.readouterr().out
        finally:
            get_settings.cache_clear()


def test_migrate_command_creates_the_schema(new_database, monkeypatch):
    with new_database() as url:
        monkeypatch.setenv("DRIFTLOC_DATABASE_URL", url)
        from service.settings import get_settings

        get_settings.cache_clear()
        try:
            assert main(["migrate"]) == 0
        finally:
            get_settings.cache_clear()
        engine = make_engine(url, pool_size=1)
        try:
            assert "logs" in inspect(engine).get_table_names()
        finally:
            engine.dispose()


def test_openapi_check_command_passes_on_the_committed_file():
    assert main(["openapi", "--check"]) == 0


@pytest.mark.parametrize("name", ["database_url", "model_dir", "max_body_bytes"])
def test_settings_come_from_driftloc_environment_variables(monkeypatch, tmp_path, name):
    from service.settings import Settings

    values = {"database_url": "sqlite:///elsewhere.db", "model_dir": str(tmp_path),
              "max_body_bytes": "4096"}
    monkeypatch.setenv(f"DRIFTLOC_{name.upper()}", values[name])
    assert str(getattr(Settings(_env_file=None), name)) == values[name]


def test_settings_read_a_dotenv_file(monkeypatch, tmp_path):
    from service.settings import DEFAULT_DATABASE_URL, Settings

    for var in ("DRIFTLOC_DATABASE_URL", "DRIFTLOC_WORKERS"):
        monkeypatch.delenv(var, raising=False)
    assert Settings(_env_file=None).database_url == DEFAULT_DATABASE_URL
    (tmp_path / ".env").write_text("DRIFTLOC_WORKERS=3\n")
    monkeypatch.chdir(tmp_path)
    assert Settings().workers == 3


def _serve(monkeypatch, database_url: str, *args: str, **env: str) -> dict:
    """``serve`` with uvicorn replaced: the arguments uvicorn was given."""
    import uvicorn

    from service.settings import get_settings

    seen: dict = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kwargs: seen.update(kwargs, app=app))
    monkeypatch.setattr(server, "check_connection", lambda url: None)  # no database behind these URLs
    monkeypatch.setenv("DRIFTLOC_DATABASE_URL", database_url)
    monkeypatch.setenv("DRIFTLOC_BOOTSTRAP_SAMPLE", "false")  # nothing to migrate
    monkeypatch.setenv("DRIFTLOC_WORKERS", env.pop("DRIFTLOC_WORKERS", "1"))  # serve sets it: restored after
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    get_settings.cache_clear()
    try:
        assert main(["serve", "--port", "1", *args]) == 0
    finally:
        get_settings.cache_clear()
    return seen


def test_serve_runs_the_app_factory_with_the_configured_workers_and_health_check_time(monkeypatch):
    seen = _serve(
        monkeypatch, "postgresql+psycopg://nobody@127.0.0.1:1/none", "--workers", "2",
        DRIFTLOC_WORKER_HEALTHCHECK_S="42",
    )
    assert seen["app"] == "service.api.app:create_app" and seen["factory"] and seen["workers"] == 2
    assert seen["timeout_worker_healthcheck"] == 42
    assert os.environ["DRIFTLOC_WORKERS"] == "2"


@pytest.mark.parametrize("how", ["flag", "environment"])
def test_serve_on_sqlite_runs_one_worker_and_says_why(monkeypatch, caplog, tmp_path, how):
    url = f"sqlite:///{tmp_path / 'fleet.db'}"
    args, env = (["--workers", "3"], {}) if how == "flag" else ([], {"DRIFTLOC_WORKERS": "3"})
    with caplog.at_level("WARNING", logger="service.cli"):
        seen = _serve(monkeypatch, url, *args, **env)
    assert seen["workers"] == 1
    assert "SQLite is served by one process: running 1 worker, not 3" in caplog.text
    assert "PostgreSQL" in caplog.text


def test_serve_accepts_and_ignores_the_retired_variables(monkeypatch, caplog):
    with caplog.at_level("WARNING", logger="service.cli"):
        seen = _serve(
            monkeypatch, "postgresql+psycopg://nobody@127.0.0.1:1/none", "--workers", "2",
            DRIFTLOC_PIN_WORKERS="true", DRIFTLOC_REBALANCE_CONNECTIONS="not even a boolean",
        )
    assert seen["workers"] == 2
    assert "DRIFTLOC_PIN_WORKERS is ignored" in caplog.text
    assert "DRIFTLOC_REBALANCE_CONNECTIONS is ignored" in caplog.text
