"""Run ids are never given out twice: on SQLite the runs table becomes AUTOINCREMENT.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-20

Without it SQLite gives a new row one more than the largest id left, so deleting the newest
run hands its id to the next one, and `navrl eval 4` in a shell history, a note or an
exported policy's sidecar silently names another run. PostgreSQL's sequences never go back:
nothing changes there.

SQLite cannot alter a primary key, so the table is rebuilt (copied, the old one dropped, the
copy renamed) in the upgrade's one transaction; :func:`navrl.store.schema.upgrade` runs it
with foreign-key enforcement off, so dropping the old table deletes no child row, and checks
every foreign key afterwards. The ids of the rows kept stay what they were; the counter
starts above the largest of them (an id deleted before this revision may still come back
once, if it was the largest).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _runs(autoincrement: bool) -> sa.Table:
    """The runs table as revisions 0001 and 0002 made it (the copy keeps every constraint:
    Alembic's batch mode reflects no CHECK constraint on SQLite)."""
    return sa.Table(
        "runs",
        sa.MetaData(),
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=128), nullable=False),
        sa.Column("algo", sa.String(length=32), nullable=False),
        sa.Column("world", sa.String(length=256), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("config", sa.JSON(), nullable=False),
        sa.Column("seed", sa.BigInteger(), nullable=False),
        sa.Column("steps_done", sa.BigInteger(), nullable=False),
        sa.Column("steps_planned", sa.BigInteger(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("navrl_version", sa.String(length=64), nullable=False),
        sa.Column("host", sa.String(length=255), nullable=False),
        sa.Column("pid", sa.Integer(), nullable=True),
        sa.Column("tags", sa.JSON(), nullable=False),
        sa.Column("notes", sa.Text(), nullable=False),
        sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint(
            "status IN ('created', 'running', 'interrupted', 'finished', 'failed')", name="ck_runs_status"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_runs"),
        sa.UniqueConstraint("name", name="uq_runs_name"),
        sqlite_autoincrement=autoincrement,
    )


def _rebuild(autoincrement: bool) -> None:
    if op.get_context().dialect.name != "sqlite":
        return
    with op.batch_alter_table(
        "runs",
        copy_from=_runs(autoincrement),
        recreate="always",
        table_kwargs={"sqlite_autoincrement": autoincrement},
    ):
        pass


def upgrade() -> None:
    _rebuild(autoincrement=True)


def downgrade() -> None:
    _rebuild(autoincrement=False)
