"""Studies over methods: a study's methods, assets and pair sides that are results made
elsewhere (``method_results``)

Revision ID: 0013_method_studies
Revises: 0012_method_results
Create Date: 2026-12-24
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0013_method_studies"
down_revision = "0012_method_results"
branch_labels = None
depends_on = None

ONE_SOURCE = ("(CASE WHEN job_id IS NULL THEN 0 ELSE 1 END) + (CASE WHEN scene_id IS NULL THEN "
              "0 ELSE 1 END) + (CASE WHEN result_id IS NULL THEN 0 ELSE 1 END) = 1")
OLD_ONE_SOURCE = "(job_id IS NULL) <> (scene_id IS NULL)"


def upgrade() -> None:
    with op.batch_alter_table("studies", schema=None) as batch_op:
        batch_op.add_column(sa.Column("methods", sa.JSON(), nullable=True))
    with op.batch_alter_table("study_assets", schema=None) as batch_op:
        batch_op.add_column(sa.Column("result_id", sa.String(length=36), nullable=True))
        batch_op.create_foreign_key(batch_op.f("fk_study_assets_result_id_method_results"),
                                    "method_results", ["result_id"], ["id"], ondelete="RESTRICT")
        batch_op.create_unique_constraint("uq_study_assets_study_result",
                                          ["study_id", "result_id"])
        batch_op.drop_constraint(op.f("ck_study_assets_one_source"), type_="check")
        batch_op.create_check_constraint("one_source", ONE_SOURCE)
    with op.batch_alter_table("study_pairs", schema=None) as batch_op:
        batch_op.alter_column("job_a_id", existing_type=sa.String(length=36), nullable=True)
        batch_op.alter_column("job_b_id", existing_type=sa.String(length=36), nullable=True)
        for side in ("a", "b"):
            batch_op.add_column(sa.Column(f"result_{side}_id", sa.String(length=36),
                                          nullable=True))
            batch_op.create_foreign_key(
                batch_op.f(f"fk_study_pairs_result_{side}_id_method_results"), "method_results",
                [f"result_{side}_id"], ["id"], ondelete="RESTRICT")


def downgrade() -> None:
    with op.batch_alter_table("study_pairs", schema=None) as batch_op:
        for side in ("b", "a"):
            batch_op.drop_constraint(f"fk_study_pairs_result_{side}_id_method_results",
                                     type_="foreignkey")
            batch_op.drop_column(f"result_{side}_id")
        batch_op.alter_column("job_b_id", existing_type=sa.String(length=36), nullable=False)
        batch_op.alter_column("job_a_id", existing_type=sa.String(length=36), nullable=False)
    with op.batch_alter_table("study_assets", schema=None) as batch_op:
        batch_op.drop_constraint(op.f("ck_study_assets_one_source"), type_="check")
        batch_op.create_check_constraint("one_source", OLD_ONE_SOURCE)
        batch_op.drop_constraint("uq_study_assets_study_result", type_="unique")
        batch_op.drop_constraint("fk_study_assets_result_id_method_results", type_="foreignkey")
        batch_op.drop_column("result_id")
    with op.batch_alter_table("studies", schema=None) as batch_op:
        batch_op.drop_column("methods")
