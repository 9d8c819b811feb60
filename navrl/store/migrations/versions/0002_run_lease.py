"""The run lease: a heartbeat beside the owner (host, pid) of a running run.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-15

A process that trains a run renews ``runs.heartbeat_at`` while it trains; another process
may take a `running` run over only when its owner is gone (a dead pid on the same host, or
a heartbeat older than the lease on another host). Adding a nullable column needs no table
rebuild on SQLite, so the foreign keys of the child tables are untouched.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("runs", sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.drop_column("heartbeat_at")
