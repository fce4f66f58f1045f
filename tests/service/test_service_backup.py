"""Backup and restore as docs/operations.md ("Backups") has them: a backup taken while the service
serves (SQLite's online ``.backup``; PostgreSQL's ``pg_dump --format=custom``), restored into a
fresh database (a new file; ``createdb`` + ``pg_restore --no-owner``), the service started on it:
every drifter, log, rejected log, track and model version, every table in fact, is there, the same
count and the same content hash, and the restored service answers what the original answered.

The database is the selected backend's (SQLite, or PostgreSQL with ``DRIFTLOC_TEST_DATABASE_URL``);
the model artifacts stay in the session's model directory (their backup is a ``tar`` of it)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import threading
import uuid
from pathlib import Path

import httpx
from sqlalchemy import create_engine, make_url, select

from service.services import make_services
from service.settings import Settings
from service.storage.engine import make_engine
from service.storage.keys import create_key
from service.storage.migrate import upgrade
from service.storage.sample import register_sample
from service.storage.tables import Base
from tests.support.localserver import running_service
from tests.support.tools import required

#: tables that must hold rows for the comparison to mean anything
POPULATED = ("drifters", "logs", "rejected_logs", "tracks", "models", "regions", "api_keys")


def table_digests(url: str) -> dict[str, tuple[int, str]]:
    """(row count, sha256 over every row in primary-key order) of each table of the schema."""
    engine = create_engine(url)
    out = {}
    try:
        with engine.connect() as conn:
            for table in Base.metadata.sorted_tables:
                digest = hashlib.sha256()
                n = 0
                for row in conn.execute(select(table).order_by(*table.primary_key.columns)):
                    digest.update(repr(tuple(row)).encode())
                    n += 1
                out[table.name] = (n, digest.hexdigest())
    finally:
        engine.dispose()
    return out


def fleet_view(base: str, key: str) -> str:
    """What the API answers about the fleet: every drifter, its logs and their tracks, the rejected
    logs and the models, as one JSON text."""
    headers = {"Authorization": f"Bearer {key}"}
    with httpx.Client(base_url=base, headers=headers, timeout=60) as c:
        view: dict[str, object] = {"models": c.get("/models?limit=500").json()["items"]}
        view["rejected"] = c.get("/rejected-logs?limit=500").json()["items"]
        drifters = c.get("/drifters?limit=500").json()["items"]
        view["drifters"] = drifters
        for d in drifters:
            logs = c.get(f"/drifters/{d['id']}/logs?limit=500").json()["items"]
            tracks = [c.get(lg["track_url"]).json() for lg in logs if lg["track_url"]]
            view[d["id"]] = {"logs": logs, "tracks": tracks, "track": c.get(d["track_url"]).json()}
    return json.dumps(view, sort_keys=True)


def _libpq(url: str) -> str:
    return make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)


def backup(url: str, target: Path) -> None:
    """The documented backup of the database at ``url`` into ``target``."""
    if url.startswith("sqlite"):
        tool = required(shutil.which("sqlite3"), "sqlite3", "sqlite3")
        subprocess.run([tool, make_url(url).database, f".backup '{target}'"], check=True, timeout=120)
    else:
        tool = required(shutil.which("pg_dump"), "pg_dump", "postgresql-client")
        subprocess.run([tool, "--format=custom", f"--file={target}", _libpq(url)], check=True, timeout=120)


def restore(dump: Path, url: str) -> None:
    """The documented restore of ``dump`` into the fresh, empty database at ``url``."""
    if url.startswith("sqlite"):
        shutil.copy(dump, make_url(url).database)  # the backup is a database file itself
    else:
        tool = required(shutil.which("pg_restore"), "pg_restore", "postgresql-client")
        subprocess.run([tool, "--no-owner", f"--dbname={_libpq(url)}", str(dump)], check=True, timeout=120)


def _env(url: str, model_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DRIFTLOC_")}
    env.update(DRIFTLOC_DATABASE_URL=url, DRIFTLOC_MODEL_DIR=str(model_dir), DRIFTLOC_BOOTSTRAP_ADMIN_KEY="false",
               DRIFTLOC_RECOVERY_INTERVAL_S="0", DRIFTLOC_UPLOAD_BURST="0")
    return env


def test_a_backup_taken_while_serving_restores_every_row(new_database, settings, app, make_log, tmp_path: Path):
    model_dir = settings.model_dir  # the sample model, built for the session (app)
    with new_database() as url:
        engine = make_engine(url, pool_size=1)
        upgrade(engine)
        engine.dispose()
        services = make_services(Settings(database_url=url, model_dir=model_dir, _env_file=None))
        try:
            with services.sessions() as s:
                register_sample(s, services.registry)  # built already: the session's model directory
                admin = create_key(s, "admin", name="backup test").key
                create_key(s, "drifter", drifter_id="b-0", name="buoy 0")
        finally:
            services.engine.dispose()
        with running_service(_env(url, model_dir), cwd=tmp_path) as service:
            headers = {"Authorization": f"Bearer {admin}"}
            with httpx.Client(base_url=service.base_url, headers=headers, timeout=60) as c:
                for i in range(6):
                    log = make_log(300 + i, steps=10, log_id=f"bk-{uuid.uuid4().hex[:8]}")
                    r = c.post(f"/drifters/b-{i % 3}/logs", content=log.model_dump_json())
                    assert r.status_code == 201, r.text
                bad = c.post("/drifters/b-1/logs", json={"log_id": "bad", "depth_m": -5})
                assert bad.status_code == 422 and "rejected_url" in bad.json()
            before = fleet_view(service.base_url, admin)

            serving, reading = threading.Event(), threading.Event()
            answered: list[int] = []

            def keep_reading() -> None:  # the service serves while the backup is taken
                with httpx.Client(base_url=service.base_url, headers=headers, timeout=60) as c:
                    while not serving.is_set():
                        answered.append(c.get("/drifters").status_code)
                        reading.set()

            reader = threading.Thread(target=keep_reading)
            reader.start()
            try:
                assert reading.wait(30)
                dump = tmp_path / "fleet.backup"
                backup(url, dump)
            finally:
                serving.set()
                reader.join()
            assert answered and set(answered) == {200}
            original = table_digests(url)

        with new_database() as fresh:
            restore(dump, fresh)
            with running_service(_env(fresh, model_dir), cwd=tmp_path) as restored:
                assert fleet_view(restored.base_url, admin) == before  # the same answers
            assert table_digests(fresh) == original  # every table: the same rows, byte for byte
    for name in POPULATED:
        assert original[name][0] > 0, f"{name} is empty: the comparison would prove nothing"
