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


def upgrade() -> None:
    with op.batch_alter_table("scenes") as batch:
        batch.add_column(sa.Column("labels_provenance", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("scenes") as batch:
        batch.drop_column("labels_provenance")
