"""shares: read-only links to a job or an experiment (the token's hash, its lifetime, revocation)

Revision ID: 0014_shares
Revises: 0013_method_studies
Create Date: 2026-12-28
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from server.core.db import UTCDateTime

revision = "0014_shares"
down_revision = "0013_method_studies"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "shares",
        sa.Column("id", sa.String(length=36), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("job_id", sa.String(length=36), nullable=True),
        sa.Column("experiment_id", sa.String(length=36), nullable=True),
        sa.Column("token_hash", sa.String(length=64), nullable=False),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.Column("expires_at", UTCDateTime(), nullable=False),
        sa.Column("revoked_at", UTCDateTime(), nullable=True),
        sa.CheckConstraint("kind IN ('job', 'experiment')", name=op.f("ck_shares_kind")),
        sa.CheckConstraint("(job_id IS NULL) <> (experiment_id IS NULL)",
                           name=op.f("ck_shares_one_target")),
        sa.ForeignKeyConstraint(["job_id"], ["jobs.id"], name=op.f("fk_shares_job_id_jobs"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["experiment_id"], ["experiments.id"],
                                name=op.f("fk_shares_experiment_id_experiments"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_shares")),
        sa.UniqueConstraint("token_hash", name=op.f("uq_shares_token_hash")),
    )
    op.create_index(op.f("ix_shares_job_id"), "shares", ["job_id"])
    op.create_index(op.f("ix_shares_experiment_id"), "shares", ["experiment_id"])


def downgrade() -> None:
    op.drop_index(op.f("ix_shares_experiment_id"), table_name="shares")
    op.drop_index(op.f("ix_shares_job_id"), table_name="shares")
    op.drop_table("shares")
