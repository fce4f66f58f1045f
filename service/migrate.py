"""Run the Alembic migrations in ``migrations/`` programmatically (``driftloc-service migrate``)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy.engine import Engine


def _migrations_dir() -> Path:
    """The Alembic directory: ``migrations/`` next to the package in a checkout (and an editable
    install), ``service/migrations`` in a wheel install (see ``pyproject.toml``)."""
    checkout = Path(__file__).resolve().parent.parent / "migrations"
    installed = Path(__file__).resolve().parent / "migrations"
    return checkout if (checkout / "env.py").is_file() else installed


MIGRATIONS_DIR = _migrations_dir()


def alembic_config() -> Config:
    """An Alembic config pointing at ``migrations/`` (no ``alembic.ini`` needed)."""
    if not (MIGRATIONS_DIR / "env.py").is_file():
        raise FileNotFoundError(f"Alembic migrations not found in {MIGRATIONS_DIR}")
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.attributes["configure_logging"] = False
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Bring the database of ``engine`` to ``revision`` (default: the newest)."""
    cfg = alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)
