"""The conditions of an evaluation: what it changed from the run's own settings (a standard
perturbation of `navrl eval --robustness`: its name and the settings it set), as JSON; null
for an evaluation under the run's own settings.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15

A nullable column: no table rebuild on SQLite; evaluations stored before it read back as
evaluations under the run's own settings.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("evaluations", sa.Column("conditions", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("evaluations") as batch:
        batch.drop_column("conditions")
