"""A study's researcher contact; per participant an admin's include/exclude decision and when
their browser could not show 3D; per trial whether a catch trial shows the pair's B result and
whether the trial was shown again after a reload or a return

Revision ID: 0011_study_validity
Revises: 0010_job_phase_losses
Create Date: 2026-12-24
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from server.core.db import UTCDateTime

revision = "0011_study_validity"
down_revision = "0010_job_phase_losses"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("studies", sa.Column("researcher_contact", sa.Text(), nullable=True))
    # null: the catch-trial rule decides; true/false: the admin excluded/included them.
    op.add_column("study_participants", sa.Column("excluded_by_admin", sa.Boolean(), nullable=True))
    op.add_column("study_participants", sa.Column("no_webgl_at", UTCDateTime(), nullable=True))
    op.add_column("study_trials", sa.Column("catch_shows_b", sa.Boolean(), nullable=False,
                                            server_default=sa.false()))
    op.add_column("study_trials", sa.Column("shown_again", sa.Boolean(), nullable=False,
                                            server_default=sa.false()))


def downgrade() -> None:
    with op.batch_alter_table("study_trials") as batch:
        batch.drop_column("shown_again")
        batch.drop_column("catch_shows_b")
    with op.batch_alter_table("study_participants") as batch:
        batch.drop_column("no_webgl_at")
        batch.drop_column("excluded_by_admin")
    with op.batch_alter_table("studies") as batch:
        batch.drop_column("researcher_contact")
