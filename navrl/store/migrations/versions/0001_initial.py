"""The first schema: runs, checkpoints and their blobs, metrics, evaluations and their episodes.

Revision ID: 0001
Revises:
Create Date: 2026-12-13

Written out in full (not created from the models), so this revision stays what it was
when the models change; the test suite checks models and migrations agree.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "runs",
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
        sa.CheckConstraint(
            "status IN ('created', 'running', 'interrupted', 'finished', 'failed')",
            name=op.f("ck_runs_status"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_runs")),
        sa.UniqueConstraint("name", name=op.f("uq_runs_name")),
    )
    op.create_table(
        "checkpoints",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("step", sa.BigInteger(), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("eval_metrics", sa.JSON(), nullable=True),
        sa.CheckConstraint("kind IN ('periodic', 'best', 'final')", name=op.f("ck_checkpoints_kind")),
        sa.CheckConstraint("step >= 0", name=op.f("ck_checkpoints_step")),
        sa.ForeignKeyConstraint(
            ["run_id"], ["runs.id"], name=op.f("fk_checkpoints_run_id_runs"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_checkpoints")),
        sa.UniqueConstraint("run_id", "kind", "step", name=op.f("uq_checkpoints_run_id_kind_step")),
    )
    op.create_table(
        "checkpoint_blobs",
        sa.Column("checkpoint_id", sa.Integer(), nullable=False),
        sa.Column("part", sa.String(length=16), nullable=False),
        sa.Column("size_bytes", sa.BigInteger(), nullable=False),
        sa.Column("sha256", sa.String(length=64), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.CheckConstraint("part IN ('state', 'weights')", name=op.f("ck_checkpoint_blobs_part")),
        sa.CheckConstraint("size_bytes >= 0", name=op.f("ck_checkpoint_blobs_size_bytes")),
        sa.ForeignKeyConstraint(
            ["checkpoint_id"],
            ["checkpoints.id"],
            name=op.f("fk_checkpoint_blobs_checkpoint_id_checkpoints"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("checkpoint_id", "part", name=op.f("pk_checkpoint_blobs")),
    )
    op.create_table(
        "metrics",
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("key", sa.String(length=200), nullable=False),
        sa.Column("step", sa.BigInteger(), nullable=False),
        sa.Column("value", sa.Double(), nullable=True),
        sa.Column("nonfinite", sa.String(length=4), nullable=True),
        sa.Column("wall_time", sa.Double(), nullable=False),
        sa.CheckConstraint("nonfinite IN ('nan', 'inf', '-inf')", name=op.f("ck_metrics_nonfinite")),
        sa.CheckConstraint("(value IS NULL) <> (nonfinite IS NULL)", name=op.f("ck_metrics_one_value")),
        sa.ForeignKeyConstraint(
            ["run_id"], ["runs.id"], name=op.f("fk_metrics_run_id_runs"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("run_id", "key", "step", name=op.f("pk_metrics")),
        sqlite_with_rowid=False,
    )
    op.create_table(
        "evaluations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("checkpoint_id", sa.Integer(), nullable=True),
        sa.Column("step", sa.BigInteger(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("world", sa.String(length=256), nullable=False),
        sa.Column("episodes", sa.Integer(), nullable=False),
        sa.Column("eval_seed", sa.BigInteger(), nullable=False),
        sa.Column("deterministic", sa.Boolean(), nullable=False),
        sa.Column("success_rate", sa.Double(), nullable=False),
        sa.Column("collision_rate", sa.Double(), nullable=False),
        sa.Column("timeout_rate", sa.Double(), nullable=False),
        sa.Column("mean_return", sa.Double(), nullable=False),
        sa.Column("mean_steps", sa.Double(), nullable=False),
        sa.Column("mean_path_length_m", sa.Double(), nullable=False),
        sa.Column("spl", sa.Double(), nullable=False),
        sa.Column("navrl_version", sa.String(length=64), nullable=False),
        sa.CheckConstraint("episodes > 0", name=op.f("ck_evaluations_episodes")),
        sa.ForeignKeyConstraint(
            ["checkpoint_id"],
            ["checkpoints.id"],
            name=op.f("fk_evaluations_checkpoint_id_checkpoints"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["run_id"], ["runs.id"], name=op.f("fk_evaluations_run_id_runs"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_evaluations")),
    )
    op.create_index(op.f("ix_evaluations_checkpoint_id"), "evaluations", ["checkpoint_id"])
    op.create_index("ix_evaluations_run_id_step", "evaluations", ["run_id", "step"])
    op.create_table(
        "evaluation_episodes",
        sa.Column("evaluation_id", sa.Integer(), nullable=False),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("seed", sa.BigInteger(), nullable=False),
        sa.Column("outcome", sa.String(length=16), nullable=False),
        sa.Column("episode_return", sa.Double(), nullable=False),
        sa.Column("steps", sa.Integer(), nullable=False),
        sa.Column("path_length_m", sa.Double(), nullable=False),
        sa.Column("optimal_distance_m", sa.Double(), nullable=True),
        sa.CheckConstraint(
            "outcome IN ('success', 'collision', 'timeout')", name=op.f("ck_evaluation_episodes_outcome")
        ),
        sa.ForeignKeyConstraint(
            ["evaluation_id"],
            ["evaluations.id"],
            name=op.f("fk_evaluation_episodes_evaluation_id_evaluations"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("evaluation_id", "index", name=op.f("pk_evaluation_episodes")),
        sqlite_with_rowid=False,
    )


def downgrade() -> None:
    op.drop_table("evaluation_episodes")
    op.drop_index("ix_evaluations_run_id_step", table_name="evaluations")
    op.drop_index(op.f("ix_evaluations_checkpoint_id"), table_name="evaluations")
    op.drop_table("evaluations")
    op.drop_table("metrics")
    op.drop_table("checkpoint_blobs")
    op.drop_table("checkpoints")
    op.drop_table("runs")
