"""scenes.labels_provenance: how a scene's labels were predicted (labels=auto), else null

Revision ID: 0003_scene_labels_provenance
Revises: 0002_study_app
Create Date: 2026-12-14
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003_scene_labels_provenance"
down_revision = "0002_study_app"
branch_labels = None
depends_on = None


# Plain ALTER TABLE on both databases (SQLite >= 3.35 drops columns): a batch copy of
# ``scenes`` would trip the jobs' foreign keys on SQLite.
def upgrade() -> None:
    op.add_column("scenes", sa.Column("labels_provenance", sa.JSON(), nullable=True))


def downgrade() -> None:
    op.drop_column("scenes", "labels_provenance")
