"""The Alembic migrations are the schema: they agree with the ORM models (autogenerate finds
nothing to do) and go down and up again cleanly, on the selected backend."""

from __future__ import annotations

from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect

from service.db import make_engine
from service.migrate import alembic_config, upgrade
from service.models import Base


def _diff(engine) -> list:
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        return compare_metadata(ctx, Base.metadata)


def test_migrations_match_the_models_and_round_trip(new_database):
    with new_database() as url:
        engine = make_engine(url, pool_size=1)
        try:
            upgrade(engine)
            assert _diff(engine) == []
            tables = set(inspect(engine).get_table_names())
            assert {"drifters", "logs", "track_points", "regions", "models", "jobs"} <= tables

            cfg = alembic_config()
            with engine.begin() as conn:
                cfg.attributes["connection"] = conn
                command.downgrade(cfg, "base")
            assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
            upgrade(engine)
            assert _diff(engine) == []
        finally:
            engine.dispose()


def test_constraint_names_follow_the_naming_convention(database_url):
    engine = make_engine(database_url, pool_size=1)
    try:
        insp = inspect(engine)
        uniques = {u["name"] for u in insp.get_unique_constraints("logs")}
        assert "uq_logs_drifter_id_log_id" in uniques
        fks = {f["name"] for f in insp.get_foreign_keys("track_points")}
        assert fks == {"fk_track_points_log_pk_logs"}
    finally:
        engine.dispose()
