"""The forecast reader of a registered model (issue 22).

``models.reader`` (the reader that read the model's source: ``roms``, ``croco`` or ``cf``) and
``models.forecast_variables`` (the velocity variables it read, e.g. ``u/v``, ``uo/vo``), from the
artifact's ``meta.forecast``. Models registered before this revision keep them NULL (not
recorded).

Revision ID: 0011_forecast_reader
Revises: 0010_outside_and_held
Create Date: 2026-12-25
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0011_forecast_reader"
down_revision: str | None = "0010_outside_and_held"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("models", sa.Column("reader", sa.String(length=32), nullable=True))
    op.add_column("models", sa.Column("forecast_variables", sa.String(length=200), nullable=True))


def downgrade() -> None:
    # ALTER TABLE ... DROP COLUMN (SQLite 3.35+), as 0007 and 0010
    op.drop_column("models", "forecast_variables")
    op.drop_column("models", "reader")
