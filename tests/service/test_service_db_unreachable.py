"""``driftloc-service migrate`` and ``serve`` on a database they cannot use: one line saying
which database and why (with what to do), a non-zero exit, no traceback. Runs the commands
against the local PostgreSQL (a database that does not exist) and a closed port: their main in
this process (settings read afresh from the environment, serve stopped before it could listen),
and docs/service.md's steps as a shell script of real processes."""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from service.storage.reachable import DatabaseUnreachable, check_connection

ROOT = Path(__file__).resolve().parents[2]
PG_SERVER = os.environ.get("DRIFTLOC_TEST_PG_SERVER", "postgresql+psycopg://postgres@127.0.0.1:5432")


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _postgres_up() -> bool:
    try:
        check_connection(f"{PG_SERVER}/postgres")
    except (DatabaseUnreachable, ModuleNotFoundError):
        return False
    return True


def _one_line(returncode: int, stderr: str) -> str:
    assert returncode == 2, (returncode, stderr)
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


@pytest.fixture
def run_command(tmp_path, monkeypatch, capsys, caplog):
    """``run_command(command, url)``: ``driftloc-service <command>`` (its main, in this process)
    on the database ``url``; returns the one line it printed on stderr, after checking the exit
    status 2, that nothing else was printed or logged (the real command logs to stderr) and that
    ``serve`` never got as far as starting the server."""
    import uvicorn

    from service.cli.main import main
    from service.settings import get_settings

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(uvicorn, "run", lambda *a, **k: pytest.fail("serve started on an unusable database"))
    caplog.set_level(logging.INFO)

    def _command(command: str, url: str) -> str:
        monkeypatch.setenv("DRIFTLOC_DATABASE_URL", url)
        argv = [command] + (["--port", str(_closed_port())] if command == "serve" else [])
        capsys.readouterr()
        caplog.clear()
        get_settings.cache_clear()
        try:
            code = main(argv)
        finally:
            get_settings.cache_clear()
        out, err = capsys.readouterr()
        assert out == "" and [r.getMessage() for r in caplog.records] == [], (out, caplog.text)
        return _one_line(code, err)

    return _command


@pytest.mark.parametrize("command", ["migrate", "serve"])
def test_a_missing_database_is_one_line_saying_how_to_create_it(command, run_command):
    if not _postgres_up():
        pytest.skip(f"no PostgreSQL at {PG_SERVER}")
    name = f"missing_{uuid.uuid4().hex[:8]}"
    line = run_command(command, f"{PG_SERVER}/{name}")
    assert line.startswith("driftloc-service: cannot use the database postgresql+psycopg://")
    assert f'database "{name}" does not exist' in line
    assert f"createdb -h 127.0.0.1 -p 5432 -U postgres {name}" in line


@pytest.mark.parametrize("command", ["migrate", "serve"])
def test_an_unreachable_server_is_one_line_naming_host_and_port(command, run_command):
    port = _closed_port()
    line = run_command(command, f"postgresql+psycopg://fleet:s3cret@127.0.0.1:{port}/fleet")
    assert f"postgresql+psycopg://fleet:***@127.0.0.1:{port}/fleet" in line
    assert "s3cret" not in line
    assert "refused" in line.lower() and str(port) in line


SERVICE_MD = ROOT / "docs" / "service.md"


def _documented_postgres_steps() -> tuple[list[str], str]:
    """The commands of docs/service.md's PostgreSQL block (comments dropped) and the error line it
    shows for a missing database."""
    text = SERVICE_MD.read_text().split("With PostgreSQL the schema is created explicitly", 1)[1]
    block = text.split("```sh\n", 1)[1].split("```", 1)[0]
    shown = text.split("```text\n", 1)[1].split("```", 1)[0].strip()
    return [line.split("  #", 1)[0].strip() for line in block.splitlines() if line.strip()], shown


def test_the_documented_postgresql_steps_create_the_database_before_migrating(tmp_path, run_command):
    """Run docs/service.md's steps up to its first ``migrate`` (its database renamed, so it is
    new): they work as written because the database is created first; and the line the doc shows
    for a missing database is the one ``migrate`` prints."""
    if not _postgres_up():
        pytest.skip(f"no PostgreSQL at {PG_SERVER}")
    steps, shown = _documented_postgres_steps()
    first_migrate = steps.index("driftloc-service migrate")
    assert steps[0].startswith("createdb ") and first_migrate > 0, steps
    name = f"fleet_{uuid.uuid4().hex[:8]}"

    missing = run_command("migrate", f"{PG_SERVER}/{name}")
    assert missing.replace(name, "fleet") == shown

    script = ['driftloc-service() { "$PY" -m service.cli "$@"; }']
    script += [step.replace(" fleet", f" {name}").replace("/fleet", f"/{name}") for step in steps[: first_migrate + 1]]
    env = {**os.environ, "PY": sys.executable, "PYTHONPATH": str(ROOT)}
    try:
        done = subprocess.run(
            ["bash", "-ec", "\n".join(script)], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300
        )
        assert done.returncode == 0, done.stderr
        check = subprocess.run(
            ["psql", "-h", "127.0.0.1", "-U", "postgres", "-d", name, "-tAc", "SELECT count(*) FROM alembic_version"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert check.stdout.strip() == "1", check.stdout + check.stderr
    finally:
        subprocess.run(
            ["dropdb", "-h", "127.0.0.1", "-U", "postgres", "--if-exists", name], capture_output=True, timeout=60
        )
