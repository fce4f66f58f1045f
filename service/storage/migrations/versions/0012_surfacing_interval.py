"""Expected surfacing interval and overdue spells of a drifter (issue 24).

``drifters.surfacing_interval_s`` (seconds between two surfacings the drifter is expected to keep,
set by an operator; NULL: not declared, never overdue) and ``drifters.overdue_log_pk`` (the
``logs.id`` of the drifter's last log whose overdue spell already raised its ``overdue`` event;
a newer log starts a new spell). Drifters stored before this revision keep them NULL.

Revision ID: 0012_surfacing_interval
Revises: 0011_forecast_reader
Create Date: 2026-12-25
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0012_surfacing_interval"
down_revision: str | None = "0011_forecast_reader"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("drifters", sa.Column("surfacing_interval_s", sa.Float(), nullable=True))
    op.add_column("drifters", sa.Column("overdue_log_pk", sa.BigInteger(), nullable=True))


def downgrade() -> None:
    # ALTER TABLE ... DROP COLUMN (SQLite 3.35+): no batch copy of ``drifters``
    op.drop_column("drifters", "overdue_log_pk")
    op.drop_column("drifters", "surfacing_interval_s")
