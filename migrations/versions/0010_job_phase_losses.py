"""jobs.phase (what the run is doing) and job_losses (a job's loss curve and the clock of its
time estimate, one row per job)

Revision ID: 0010_job_phase_losses
Revises: 0009_throttles_revoked_sessions
Create Date: 2026-12-18
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from server.core.db import UTCDateTime

revision = "0010_job_phase_losses"
down_revision = "0009_throttles_revoked_sessions"
branch_labels = None
depends_on = None


# A plain ADD COLUMN on both databases: a batch copy of ``jobs`` would trip the foreign keys of
# the study's and the experiments' tables on SQLite.
def upgrade() -> None:
    op.add_column("jobs", sa.Column("phase", sa.String(length=32), nullable=True))
    op.create_table(
        "job_losses",
        sa.Column("job_id", sa.String(length=36), nullable=False),
        sa.Column("attempt", sa.Integer(), nullable=False),
        sa.Column("history", sa.JSON(), nullable=False),
        sa.Column("clock", sa.JSON(), nullable=False),
        sa.Column("updated_at", UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(["job_id"], ["jobs.id"], name=op.f("fk_job_losses_job_id_jobs"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("job_id", name=op.f("pk_job_losses")),
    )


def downgrade() -> None:
    op.drop_table("job_losses")
    op.drop_column("jobs", "phase")
