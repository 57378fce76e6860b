"""scenes.content_hash: the sha256 of an upload's files and what they mean, so that the same
upload returns the scene stored before (null for scenes stored before this revision)

Revision ID: 0007_scene_content_hash
Revises: 0006_worker_models
Create Date: 2026-12-18
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007_scene_content_hash"
down_revision = "0006_worker_models"
branch_labels = None
depends_on = None


# Plain ALTER TABLE and CREATE INDEX on both databases: a batch copy of ``scenes`` would trip
# the jobs' foreign keys on SQLite. A unique index lets any number of nulls through on both.
def upgrade() -> None:
    op.add_column("scenes", sa.Column("content_hash", sa.String(length=64), nullable=True))
    op.create_index(op.f("ix_scenes_content_hash"), "scenes", ["content_hash"], unique=True)


def downgrade() -> None:
    op.drop_index(op.f("ix_scenes_content_hash"), table_name="scenes")
    op.drop_column("scenes", "content_hash")
