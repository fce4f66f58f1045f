"""The distribution carries what an installed service needs at run time, not only a checkout:
the Alembic migrations (``service/storage/migrations``), every sub-package, the sample and the
dashboard."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _isolation() -> list[str]:
    """``--no-build-isolation`` when this environment has the build backend (setuptools, pinned
    in constraints.txt): pip then skips installing one into a fresh build environment (about 10 s
    of a 15 s build here); else pip's isolated build."""
    try:
        import setuptools  # noqa: F401
    except ImportError:
        return []
    return ["--no-build-isolation"]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", *_isolation(), str(ROOT), "-w", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    if proc.returncode != 0:
        pytest.fail(f"pip wheel failed: {proc.stderr[-2000:]}")
    (path,) = out.glob("driftloc-*.whl")
    return zipfile.ZipFile(path)


def test_wheel_carries_every_migration(wheel: zipfile.ZipFile) -> None:
    names = set(wheel.namelist())
    migrations = ROOT / "service" / "storage" / "migrations"
    expected = {f"service/storage/migrations/versions/{p.name}" for p in (migrations / "versions").glob("*.py")}
    assert expected, "no migrations in the checkout"
    assert expected | {"service/storage/migrations/env.py", "service/storage/migrations/script.py.mako"} <= names


def test_wheel_carries_every_module_of_the_checkout(wheel: zipfile.ZipFile) -> None:
    """Package discovery: a new sub-package is installed without touching pyproject.toml."""
    names = set(wheel.namelist())
    modules = {p.relative_to(ROOT).as_posix() for top in ("driftloc", "service") for p in (ROOT / top).rglob("*.py")}
    assert {"service/api/routes/logs.py", "service/client/drifter.py", "driftloc/geometry.py"} <= modules
    assert modules <= names, sorted(modules - names)


def test_wheel_carries_the_sample_and_the_dashboard(wheel: zipfile.ZipFile) -> None:
    names = set(wheel.namelist())
    assert "driftloc/data/WCOFS_subset.nc" in names
    static = ROOT / "service" / "dashboard" / "static"
    files = {f"service/dashboard/static/{p.relative_to(static).as_posix()}" for p in static.rglob("*") if p.is_file()}
    assert "service/dashboard/static/index.html" in files and files <= names
