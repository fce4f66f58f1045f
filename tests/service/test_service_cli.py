"""``driftloc-service``: a new user's first ``serve`` migrates SQLite, builds and registers the
sample model, and accepts a log; ``migrate`` and ``openapi --check`` work."""

from __future__ import annotations

import os
from pathlib import Path

import httpx
import pytest
from sqlalchemy import inspect

from service.cli import main
from service.db import make_engine
from service.localserver import running_service


def test_first_serve_on_sqlite_bootstraps_and_accepts_a_log(tmp_path: Path, make_log):
    env = {k: v for k, v in os.environ.items() if not k.startswith("DRIFTLOC_")}
    env.update(DRIFTLOC_DATABASE_URL=f"sqlite:///{tmp_path / 'fleet.db'}",
               DRIFTLOC_MODEL_DIR=str(tmp_path / "models"))
    with running_service(env, cwd=tmp_path) as service:
        base = service.base_url
        log = make_log(80, steps=10)
        r = httpx.post(f"{base}/drifters/first/logs", json=log.model_dump(mode="json"), timeout=30)
        assert r.status_code == 201, r.text
        r = httpx.get(f"{base}{r.json()['track_url']}", timeout=30)
        assert len(r.json()["geometry"]["coordinates"]) == 11
    assert any((tmp_path / "models").iterdir())  # the sample model was built there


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
