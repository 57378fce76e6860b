"""method_results: results of a scene made by other code (``POST /scenes/{id}/results``)

Revision ID: 0012_method_results
Revises: 0011_study_validity
Create Date: 2026-12-24
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from server.core.db import UTCDateTime

revision = "0012_method_results"
down_revision = "0011_study_validity"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "method_results",
        sa.Column("id", sa.String(length=36), nullable=False),
        sa.Column("scene_id", sa.String(length=36), nullable=False),
        sa.Column("method", sa.String(length=64), nullable=False),
        sa.Column("prompts", sa.JSON(), nullable=False),
        sa.Column("notes", sa.Text(), nullable=False),
        sa.Column("mesh_path", sa.String(length=1024), nullable=False),
        sa.Column("files", sa.JSON(), nullable=False),
        sa.Column("canonical_path", sa.String(length=1024), nullable=False),
        sa.Column("colour_kind", sa.String(length=16), nullable=False),
        sa.Column("num_vertices", sa.Integer(), nullable=False),
        sa.Column("num_faces", sa.Integer(), nullable=False),
        sa.Column("distance", sa.Float(), nullable=False),
        sa.Column("tolerance", sa.Float(), nullable=False),
        sa.Column("warnings", sa.JSON(), nullable=False),
        sa.Column("content_hash", sa.String(length=64), nullable=False),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(["scene_id"], ["scenes.id"],
                                name=op.f("fk_method_results_scene_id_scenes"),
                                ondelete="RESTRICT"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_method_results")),
        sa.UniqueConstraint("content_hash", name=op.f("uq_method_results_content_hash")),
    )
    op.create_index(op.f("ix_method_results_scene_id"), "method_results", ["scene_id"])
    op.create_index(op.f("ix_method_results_method"), "method_results", ["method"])
    op.create_index("ix_method_results_scene_method", "method_results", ["scene_id", "method"])


def downgrade() -> None:
    op.drop_index("ix_method_results_scene_method", table_name="method_results")
    op.drop_index(op.f("ix_method_results_method"), table_name="method_results")
    op.drop_index(op.f("ix_method_results_scene_id"), table_name="method_results")
    op.drop_table("method_results")
