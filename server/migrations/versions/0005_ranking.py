"""Ranking: a duplicate fingerprint, RPE per metre and the KITTI segment metric per submission.

Revision ID: 0005_ranking
Revises: 0004_origin
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005_ranking"
down_revision = "0004_origin"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("submissions") as batch:
        batch.add_column(sa.Column("fingerprint", sa.String(64), nullable=True))
        batch.add_column(sa.Column("rpe_mean", sa.Float, nullable=True))
        batch.add_column(sa.Column("kitti_t_percent", sa.Float, nullable=True))
    op.create_index("ix_submissions_fingerprint", "submissions", ["fingerprint"])


def downgrade() -> None:
    op.drop_index("ix_submissions_fingerprint", "submissions")
    with op.batch_alter_table("submissions") as batch:
        batch.drop_column("kitti_t_percent")
        batch.drop_column("rpe_mean")
        batch.drop_column("fingerprint")
