"""study_participants.practice_done_at: when a participant finished the practice trial of the
instructions page (null: not yet; participants who enrolled before this revision count as done,
since they started without one)

Revision ID: 0008_participant_practice
Revises: 0007_scene_content_hash
Create Date: 2026-12-18
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from server.core.db import UTCDateTime

revision = "0008_participant_practice"
down_revision = "0007_scene_content_hash"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("study_participants",
                  sa.Column("practice_done_at", UTCDateTime(), nullable=True))
    op.execute("UPDATE study_participants SET practice_done_at = consented_at")


def downgrade() -> None:
    with op.batch_alter_table("study_participants") as batch:
        batch.drop_column("practice_done_at")
