"""Initial schema: users, submissions, jobs, sequence settings.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "users",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(80), nullable=False, unique=True),
        sa.Column("token_hash", sa.String(64), nullable=False, unique=True),
        sa.Column("is_admin", sa.Boolean, nullable=False, server_default=sa.false()),
        sa.Column("created_at", sa.DateTime, nullable=False),
    )
    op.create_table(
        "submissions",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("user_id", sa.Integer, sa.ForeignKey("users.id"), nullable=False, index=True),
        sa.Column("sequence", sa.String(40), nullable=False, index=True),
        sa.Column("method", sa.String(80), nullable=False),
        sa.Column("sensor", sa.String(16), nullable=False),
        sa.Column("frame", sa.String(16), nullable=False),
        sa.Column("filename", sa.String(255), nullable=False),
        sa.Column("format", sa.String(32), nullable=False),
        sa.Column("raw", sa.LargeBinary, nullable=False),
        sa.Column("raw_sha256", sa.String(64), nullable=False),
        sa.Column("paper_url", sa.String(500)),
        sa.Column("code_url", sa.String(500)),
        sa.Column("cpu_percent", sa.Float),
        sa.Column("ram_mb", sa.Float),
        sa.Column("pose_rate_hz", sa.Float),
        sa.Column("platform", sa.String(80)),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("gt_file", sa.String(255)),
        sa.Column("ape_mean", sa.Float),
        sa.Column("ape_std", sa.Float),
        sa.Column("ape_rmse", sa.Float),
        sa.Column("coverage", sa.Float),
        sa.Column("matched", sa.Integer),
        sa.Column("diverged", sa.Boolean, nullable=False, server_default=sa.false()),
        sa.Column("diverged_reason", sa.Text),
        sa.Column("score_json", sa.Text),
        sa.Column("warnings_json", sa.Text, nullable=False),
        sa.Column("error", sa.Text),
        sa.Column("created_at", sa.DateTime, nullable=False, index=True),
        sa.Column("updated_at", sa.DateTime, nullable=False),
        sa.Column("deleted_at", sa.DateTime),
    )
    op.create_table(
        "jobs",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("kind", sa.String(32), nullable=False, index=True),
        sa.Column("sequence", sa.String(40)),
        sa.Column("params_json", sa.Text, nullable=False),
        sa.Column("status", sa.String(16), nullable=False, index=True),
        sa.Column("progress", sa.Float, nullable=False),
        sa.Column("stage", sa.String(200)),
        sa.Column("message", sa.Text),
        sa.Column("log_tail", sa.Text, nullable=False),
        sa.Column("error", sa.Text),
        sa.Column("result_json", sa.Text),
        sa.Column("artifacts_dir", sa.String(500)),
        sa.Column("user_id", sa.Integer, sa.ForeignKey("users.id")),
        sa.Column("rerun_of", sa.Integer, sa.ForeignKey("jobs.id")),
        sa.Column("cancel_requested", sa.Boolean, nullable=False, server_default=sa.false()),
        sa.Column("pid", sa.Integer),
        sa.Column("created_at", sa.DateTime, nullable=False),
        sa.Column("started_at", sa.DateTime),
        sa.Column("finished_at", sa.DateTime),
        sa.Column("heartbeat_at", sa.DateTime),
    )
    op.create_table(
        "sequence_settings",
        sa.Column("name", sa.String(40), primary_key=True),
        sa.Column("hidden_ground_truth", sa.Boolean, nullable=False, server_default=sa.false()),
        sa.Column("updated_at", sa.DateTime, nullable=False),
    )


def downgrade() -> None:
    for table in ("sequence_settings", "jobs", "submissions", "users"):
        op.drop_table(table)
