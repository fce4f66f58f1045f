"""Faults during uploads, each forced for real:

* PostgreSQL stops while an upload is being processed (a throwaway cluster of our own on a free
  port, stopped with ``pg_ctl stop -m fast`` and started again; the shared cluster is never
  touched): the client gets a 503 with ``Retry-After``, no track is half-written, and the retried
  upload succeeds, once;
* the process is killed (SIGKILL) between storing a log and storing its track: at the next start
  the recovery sweep finds the ``received`` log and processes it, one track and no duplicate;
* several clients upload the same log at once: exactly one is stored.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import anyio
import pytest
from sqlalchemy import create_engine, func, select, text

from service.api.app import create_app
from service.settings import Settings
from service.storage.engine import make_engine
from service.storage.keys import create_key
from service.storage.migrate import upgrade
from service.storage.sample import ensure_sample_model
from service.storage.tables import Drifter, Log, LogStatus, Region, TrackRecord
from tests.support.localserver import free_port

pytestmark = pytest.mark.anyio

PG_BIN = Path(os.environ.get("DRIFTLOC_PG_BIN", "/usr/lib/postgresql/15/bin"))


def stored(sessions, drifter_id: str) -> dict[str, object]:
    """What is stored for a drifter: its logs' statuses, track points, regions, last position."""
    with sessions() as s:
        statuses = list(s.scalars(select(Log.status).where(Log.drifter_id == drifter_id)))
        points = s.scalar(select(func.coalesce(func.sum(TrackRecord.n_points), 0)).join(Log).where(Log.drifter_id == drifter_id))
        regions = s.scalar(select(func.count()).select_from(Region).join(Log).where(Log.drifter_id == drifter_id))
        drifter = s.get(Drifter, drifter_id)
        last = drifter.last_time if drifter is not None else None
        s.rollback()
    return {"logs": statuses, "points": points, "regions": regions, "last_time": last}


# --------------------------------------------------------------------------- a throwaway cluster


@dataclass
class Cluster:
    """A PostgreSQL cluster of this test alone (initdb in a temp dir, its own port)."""

    data: Path
    port: int
    run_as: list[str]

    @property
    def url(self) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def _pg_ctl(self, *args: str) -> None:
        subprocess.run(
            [*self.run_as, str(PG_BIN / "pg_ctl"), "-D", str(self.data), "-w", *args],
            check=True,
            capture_output=True,
            timeout=60,
        )

    def start(self) -> None:
        options = f"-p {self.port} -k {self.data.parent} -c listen_addresses=127.0.0.1 -c fsync=off"
        self._pg_ctl("-o", options, "-l", str(self.data.parent / "server.log"), "start")

    def stop(self) -> None:
        self._pg_ctl("-m", "fast", "stop")  # ends every connection at once


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    if not (PG_BIN / "initdb").is_file():
        pytest.skip(f"no PostgreSQL server binaries in {PG_BIN} (initdb): cannot run a throwaway cluster")
    root = Path(tempfile.mkdtemp(prefix="driftloc-pg-"))
    run_as: list[str] = []
    if os.geteuid() == 0:  # initdb and pg_ctl refuse to run as root
        if shutil.which("runuser") is None:
            pytest.skip("running as root without runuser: cannot start PostgreSQL as its own user")
        run_as = ["runuser", "-u", "postgres", "--"]
        shutil.chown(root, "postgres", "postgres")
    data = root / "data"
    subprocess.run(
        [*run_as, str(PG_BIN / "initdb"), "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-sync"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    c = Cluster(data, free_port(), run_as)
    c.start()
    try:
        yield c
    finally:
        try:
            c.stop()
        except subprocess.CalledProcessError:
            pass  # already stopped
        shutil.rmtree(root, ignore_errors=True)


# --------------------------------------------------------------------------- a database of its own


@dataclass
class Fleet:
    settings: Settings
    key: str  #: an admin key of this database


def own_fleet(url: str, base_settings, model_dir: Path, **overrides) -> Fleet:
    """Migrate ``url``, register the sample's model there, create an admin key."""
    engine = make_engine(url, pool_size=1)
    upgrade(engine)
    engine.dispose()
    settings = base_settings.model_copy(update={"database_url": url, **overrides})
    app = create_app(settings)
    services = app.state.services
    with services.sessions() as s:
        services.registry.register(s, str(ensure_sample_model(model_dir)))
        key = create_key(s, "admin").key
    services.engine.dispose()
    return Fleet(settings, key)


async def test_postgres_stopping_mid_upload_is_a_503_to_retry_and_the_retry_succeeds_once(
    cluster, settings, make_log, asgi_client, monkeypatch
):
    admin = create_engine(cluster.url, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text("CREATE DATABASE fault"))
    admin.dispose()
    url = cluster.url.rsplit("/", 1)[0] + "/fault"
    fleet = own_fleet(url, settings, settings.model_dir, db_pool_size=2)
    app = create_app(fleet.settings)
    sessions = app.state.services.sessions

    import service.ingest.pipeline as ingest

    reached, go_on = threading.Event(), threading.Event()
    real_localize = ingest.localize_loaded

    def held(*args, **kwargs):  # the log is stored; stop here until the database is gone
        reached.set()
        assert go_on.wait(60)
        return real_localize(*args, **kwargs)

    monkeypatch.setattr(ingest, "localize_loaded", held)
    log = make_log(400, steps=30)
    drifter_id = "pg-fault"
    try:
        async with asgi_client(app, fleet.key) as c:
            async with anyio.create_task_group() as tg:
                answer: dict = {}

                async def upload() -> None:
                    answer["r"] = await c.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))

                tg.start_soon(upload)
                assert await anyio.to_thread.run_sync(reached.wait, 60)
                await anyio.to_thread.run_sync(cluster.stop)
                go_on.set()
            r = answer["r"]
            assert r.status_code == 503, r.text
            assert r.headers["content-type"] == "application/problem+json"
            assert r.headers["retry-after"] == "1" and r.json()["type"].endswith("database-unavailable")

            await anyio.to_thread.run_sync(cluster.start)
            monkeypatch.setattr(ingest, "localize_loaded", real_localize)
            # nothing half-written: the log as received (to be processed), no track, no region
            assert stored(sessions, drifter_id) == {
                "logs": [LogStatus.received],
                "points": 0,
                "regions": 0,
                "last_time": None,
            }
            retried = await c.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
            assert retried.status_code == 201, retried.text
            assert "idempotent-replayed" not in retried.headers  # processed now, by the retry
            again = await c.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
            assert again.headers["idempotent-replayed"] == "true" and again.json() == retried.json()
        after = stored(sessions, drifter_id)
        assert (after["logs"], after["points"], after["regions"]) == ([LogStatus.done], 31, 1)
    finally:
        go_on.set()
        app.state.services.engine.dispose()


# --------------------------------------------------------------------------- killed mid-upload

KILLED_UPLOAD = """
import os, signal, sys
import service.ingest.pipeline as ingest
from service.services import make_services
from service.settings import Settings

url, model_dir, drifter_id, key = sys.argv[1:5]
services = make_services(Settings(database_url=url, model_dir=model_dir, lease_s=0.5, _env_file=None))
ingest.localize_loaded = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)  # after the log is stored
with services.sessions() as session:
    ingest.ingest_upload(session, services.registry, drifter_id, sys.stdin.buffer.read(), max_steps=1000,
                         api_key=key, options=services.ingest_options)
print("not killed")
"""


async def test_a_process_killed_between_log_and_track_is_recovered_at_restart(
    new_database, settings, make_log, asgi_client
):
    log = make_log(401, steps=25)
    drifter_id = "killed-mid-upload"
    with new_database() as url:
        fleet = own_fleet(url, settings, settings.model_dir, recovery_interval_s=0.2)
        proc = subprocess.run(
            [sys.executable, "-c", KILLED_UPLOAD, url, str(settings.model_dir), drifter_id, fleet.key],
            input=log.model_dump_json().encode(),
            capture_output=True,
            timeout=180,
            cwd=Path(__file__).resolve().parents[2],
        )
        assert proc.returncode == -9, proc.stderr.decode()[-2000:]
        app = create_app(fleet.settings)  # the restart
        sessions = app.state.services.sessions
        assert stored(sessions, drifter_id) == {
            "logs": [LogStatus.received],
            "points": 0,
            "regions": 0,
            "last_time": None,
        }
        try:
            async with app.router.lifespan_context(app):  # starts the recovery sweep
                deadline = time.monotonic() + 60
                while stored(sessions, drifter_id)["logs"] != [LogStatus.done]:
                    assert time.monotonic() < deadline, "the stranded log was not recovered"
                    await anyio.sleep(0.1)
                async with asgi_client(app, fleet.key) as c:  # the drifter sends it again
                    r = await c.post(f"/drifters/{drifter_id}/logs", json=log.model_dump(mode="json"))
                    assert r.status_code == 201 and r.headers["idempotent-replayed"] == "true"
                    assert r.json()["n_steps"] == 25 and r.json()["last"] is not None
            after = stored(sessions, drifter_id)
            assert (after["logs"], after["points"], after["regions"]) == ([LogStatus.done], 26, 1)
            assert after["last_time"] is not None
        finally:
            app.state.services.engine.dispose()


# --------------------------------------------------------------------------- concurrent duplicates


async def test_concurrent_duplicates_from_several_clients_are_stored_once(
    app, make_log, drifter_id, drifter_key, asgi_client
):
    log = make_log(402, steps=60).model_dump(mode="json")
    clients = [asgi_client(app, drifter_key(drifter_id)) for _ in range(6)]  # six clients, keys of their own
    responses: list = []

    async def upload(client) -> None:
        async with client:
            responses.append(await client.post(f"/drifters/{drifter_id}/logs", json=log))

    async with anyio.create_task_group() as tg:
        for client in clients:
            tg.start_soon(upload, client)
    assert [r.status_code for r in responses] == [201] * 6, [r.text for r in responses]
    assert len({r.text for r in responses}) == 1
    assert sum("idempotent-replayed" not in r.headers for r in responses) == 1
    after = stored(app.state.services.sessions, drifter_id)
    assert (after["logs"], after["points"], after["regions"]) == ([LogStatus.done], 61, 1)
