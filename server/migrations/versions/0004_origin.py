"""Where a submission comes from: origin 'user' (uploaded, resources self-reported), 'measured' (a baseline job
ran the pipeline here: resources measured, pipeline version and parameters recorded) or 'published'; and the
job and pipeline run of a measured row.

Revision ID: 0004_origin
Revises: 0001
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004_origin"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("submissions") as batch:
        batch.add_column(sa.Column("origin", sa.String(16), nullable=False, server_default="user"))
        batch.add_column(sa.Column("job_id", sa.Integer, nullable=True))
        batch.add_column(sa.Column("run_json", sa.Text, nullable=True))
        batch.create_index("ix_submissions_origin", ["origin"])


def downgrade() -> None:
    with op.batch_alter_table("submissions") as batch:
        batch.drop_index("ix_submissions_origin")
        batch.drop_column("run_json")
        batch.drop_column("job_id")
        batch.drop_column("origin")
