"""The sweep driver's lease: the host, pid and heartbeat of the ``navrl sweep`` process that
runs a sweep's trials now, so that a second driver of one sweep is refused instead of
failing the first one's trials.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-20

Three nullable columns; no table rebuild on SQLite.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("sweeps", sa.Column("driver_host", sa.String(length=255), nullable=True))
    op.add_column("sweeps", sa.Column("driver_pid", sa.Integer(), nullable=True))
    op.add_column("sweeps", sa.Column("driver_heartbeat_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("sweeps") as batch:
        batch.drop_column("driver_heartbeat_at")
        batch.drop_column("driver_pid")
        batch.drop_column("driver_host")
