"""Service configuration from ``DRIFTLOC_*`` environment variables or a ``.env`` file."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_DATABASE_URL = "sqlite:///./driftloc.db"


class Settings(BaseSettings):
    """All knobs of the service; every field is read from ``DRIFTLOC_<FIELD NAME>``."""

    model_config = SettingsConfigDict(
        env_prefix="DRIFTLOC_", env_file=".env", extra="ignore", protected_namespaces=()
    )

    database_url: str = Field(
        DEFAULT_DATABASE_URL,
        description="SQLAlchemy URL: sqlite:///FILE (embedded default) or "
        "postgresql+psycopg://USER@HOST:PORT/DB",
    )
    model_dir: Path = Field(
        Path("./models"),
        description="directory of model artifacts; relative paths given to POST /models "
        "resolve against it, and the sample model is built here",
    )
    workers: int = Field(1, ge=1, description="uvicorn worker processes for `serve`")
    localize_threads: int = Field(
        4, ge=1, description="threads per process running ingest (Viterbi + database writes)"
    )
    numba_threads: int = Field(
        1, ge=1, description="numba threads per localization (parallelism comes from "
        "concurrent requests; raise it for very large models)"
    )
    db_pool_size: int = Field(8, ge=1, description="database connections kept per process")
    api_keys_file: Path | None = Field(
        None, description="API keys file (placeholder: access control arrives with issue 6)"
    )
    max_body_bytes: int = Field(
        2_000_000, ge=1024, description="largest request body accepted (413 above)"
    )
    max_log_steps: int = Field(
        20_000, ge=1, description="most compass readings accepted in one log (422 above)"
    )
    model_cache_size: int = Field(4, ge=1, description="loaded models kept in memory (LRU)")
    inflight_wait_s: float = Field(
        20.0,
        gt=0,
        description="how long a duplicate upload waits for the same log being processed "
        "elsewhere before answering 409 (retry later)",
    )
    lease_s: float = Field(
        60.0,
        gt=0,
        description="seconds a request may hold a received log before another request "
        "may take over its processing (crash recovery)",
    )
    bootstrap_sample: bool | None = Field(
        None,
        description="on `serve`, migrate and register the shipped sample model; "
        "default: only for SQLite",
    )

    @property
    def is_sqlite(self) -> bool:
        return self.database_url.startswith("sqlite")

    @property
    def should_bootstrap(self) -> bool:
        return self.is_sqlite if self.bootstrap_sample is None else self.bootstrap_sample


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Process-wide settings, read once."""
    return Settings()
