"""study app tables: studies, comparisons, pairs, assets, participants, groups, trials, choices

Revision ID: 0002_study_app
Revises: 0001_scenes_jobs
Create Date: 2025-12-12
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from server.core.db import UTCDateTime


revision = '0002_study_app'
down_revision = '0001_scenes_jobs'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('studies',
    sa.Column('id', sa.String(length=36), nullable=False),
    sa.Column('name', sa.String(length=255), nullable=False),
    sa.Column('title', sa.String(length=255), nullable=False),
    sa.Column('consent_text', sa.Text(), nullable=False),
    sa.Column('group_size', sa.Integer(), nullable=False),
    sa.Column('groups_per_participant', sa.Integer(), nullable=False),
    sa.Column('catch_trials', sa.Integer(), nullable=False),
    sa.Column('exclusion_enabled', sa.Boolean(), nullable=False),
    sa.Column('max_catch_failure_rate', sa.Float(), nullable=False),
    sa.Column('completion_code', sa.String(length=64), nullable=True),
    sa.Column('draw_seq', sa.Integer(), nullable=False),
    sa.Column('created_at', UTCDateTime(), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_studies'))
    )
    op.create_table('study_comparisons',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('study_id', sa.String(length=36), nullable=False),
    sa.Column('position', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=255), nullable=False),
    sa.Column('setting_a', sa.JSON(), nullable=False),
    sa.Column('setting_b', sa.JSON(), nullable=False),
    sa.ForeignKeyConstraint(['study_id'], ['studies.id'], name=op.f('fk_study_comparisons_study_id_studies'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_study_comparisons')),
    sa.UniqueConstraint('study_id', 'name', name='uq_study_comparisons_study_name')
    )
    with op.batch_alter_table('study_comparisons', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_study_comparisons_study_id'), ['study_id'], unique=False)

    op.create_table('study_participants',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('study_id', sa.String(length=36), nullable=False),
    sa.Column('code', sa.String(length=32), nullable=False),
    sa.Column('external_id', sa.String(length=255), nullable=True),
    sa.Column('completion_code', sa.String(length=64), nullable=False),
    sa.Column('consented_at', UTCDateTime(), nullable=False),
    sa.Column('finished_at', UTCDateTime(), nullable=True),
    sa.Column('user_agent', sa.String(length=512), nullable=True),
    sa.ForeignKeyConstraint(['study_id'], ['studies.id'], name=op.f('fk_study_participants_study_id_studies'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_study_participants')),
    sa.UniqueConstraint('study_id', 'code', name='uq_study_participants_code'),
    sa.UniqueConstraint('study_id', 'external_id', name='uq_study_participants_external')
    )
    with op.batch_alter_table('study_participants', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_study_participants_study_id'), ['study_id'], unique=False)

    op.create_table('study_assets',
    sa.Column('token', sa.String(length=32), nullable=False),
    sa.Column('study_id', sa.String(length=36), nullable=False),
    sa.Column('job_id', sa.String(length=36), nullable=True),
    sa.Column('scene_id', sa.String(length=36), nullable=True),
    sa.CheckConstraint('(job_id IS NULL) <> (scene_id IS NULL)', name=op.f('ck_study_assets_one_source')),
    sa.ForeignKeyConstraint(['job_id'], ['jobs.id'], name=op.f('fk_study_assets_job_id_jobs'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['scene_id'], ['scenes.id'], name=op.f('fk_study_assets_scene_id_scenes'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['study_id'], ['studies.id'], name=op.f('fk_study_assets_study_id_studies'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('token', name=op.f('pk_study_assets')),
    sa.UniqueConstraint('study_id', 'job_id', name='uq_study_assets_study_job'),
    sa.UniqueConstraint('study_id', 'scene_id', name='uq_study_assets_study_scene')
    )
    with op.batch_alter_table('study_assets', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_study_assets_study_id'), ['study_id'], unique=False)

    op.create_table('study_groups',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('index', sa.Integer(), nullable=False),
    sa.Column('size', sa.Integer(), nullable=False),
    sa.Column('created_at', UTCDateTime(), nullable=False),
    sa.ForeignKeyConstraint(['participant_id'], ['study_participants.id'], name=op.f('fk_study_groups_participant_id_study_participants'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_study_groups')),
    sa.UniqueConstraint('participant_id', 'index', name='uq_study_groups_index')
    )
    with op.batch_alter_table('study_groups', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_study_groups_participant_id'), ['participant_id'], unique=False)

    op.create_table('study_pairs',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('study_id', sa.String(length=36), nullable=False),
    sa.Column('comparison_id', sa.Integer(), nullable=False),
    sa.Column('scene_id', sa.String(length=36), nullable=False),
    sa.Column('job_a_id', sa.String(length=36), nullable=False),
    sa.Column('job_b_id', sa.String(length=36), nullable=False),
    sa.Column('prompt', sa.Text(), nullable=False),
    sa.Column('asset_original', sa.String(length=32), nullable=False),
    sa.Column('asset_a', sa.String(length=32), nullable=False),
    sa.Column('asset_b', sa.String(length=32), nullable=False),
    sa.Column('assigned_count', sa.Integer(), nullable=False),
    sa.Column('created_at', UTCDateTime(), nullable=False),
    sa.ForeignKeyConstraint(['asset_a'], ['study_assets.token'], name=op.f('fk_study_pairs_asset_a_study_assets'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['asset_b'], ['study_assets.token'], name=op.f('fk_study_pairs_asset_b_study_assets'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['asset_original'], ['study_assets.token'], name=op.f('fk_study_pairs_asset_original_study_assets'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['comparison_id'], ['study_comparisons.id'], name=op.f('fk_study_pairs_comparison_id_study_comparisons'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['job_a_id'], ['jobs.id'], name=op.f('fk_study_pairs_job_a_id_jobs'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['job_b_id'], ['jobs.id'], name=op.f('fk_study_pairs_job_b_id_jobs'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['scene_id'], ['scenes.id'], name=op.f('fk_study_pairs_scene_id_scenes'), ondelete='RESTRICT'),
    sa.ForeignKeyConstraint(['study_id'], ['studies.id'], name=op.f('fk_study_pairs_study_id_studies'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_study_pairs')),
    sa.UniqueConstraint('comparison_id', 'job_a_id', 'job_b_id', name='uq_study_pairs_jobs')
    )
    with op.batch_alter_table('study_pairs', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_study_pairs_comparison_id'), ['comparison_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_study_pairs_study_id'), ['study_id'], unique=False)

    op.create_table('study_trials',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('token', sa.String(length=32), nullable=False),
    sa.Column('group_id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('position', sa.Integer(), nullable=False),
    sa.Column('pair_id', sa.Integer(), nullable=False),
    sa.Column('is_catch', sa.Boolean(), nullable=False),
    sa.Column('a_on_left', sa.Boolean(), nullable=False),
    sa.Column('first_shown_at', UTCDateTime(), nullable=True),
    sa.ForeignKeyConstraint(['group_id'], ['study_groups.id'], name=op.f('fk_study_trials_group_id_study_groups'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['pair_id'], ['study_pairs.id'], name=op.f('fk_study_trials_pair_id_study_pairs'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['participant_id'], ['study_participants.id'], name=op.f('fk_study_trials_participant_id_study_participants'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_study_trials')),
    sa.UniqueConstraint('group_id', 'position', name='uq_study_trials_position'),
    sa.UniqueConstraint('token', name='uq_study_trials_token')
    )
    with op.batch_alter_table('study_trials', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_study_trials_group_id'), ['group_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_study_trials_pair_id'), ['pair_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_study_trials_participant_id'), ['participant_id'], unique=False)

    op.create_table('study_choices',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('trial_id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('side', sa.String(length=8), nullable=False),
    sa.Column('chose_a', sa.Boolean(), nullable=False),
    sa.Column('response_ms', sa.Integer(), nullable=True),
    sa.Column('created_at', UTCDateTime(), nullable=False),
    sa.CheckConstraint("side IN ('left', 'right')", name=op.f('ck_study_choices_side')),
    sa.ForeignKeyConstraint(['participant_id'], ['study_participants.id'], name=op.f('fk_study_choices_participant_id_study_participants'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['trial_id'], ['study_trials.id'], name=op.f('fk_study_choices_trial_id_study_trials'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_study_choices')),
    sa.UniqueConstraint('trial_id', name='uq_study_choices_trial')
    )
    with op.batch_alter_table('study_choices', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_study_choices_participant_id'), ['participant_id'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('study_choices', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_choices_participant_id'))

    op.drop_table('study_choices')
    with op.batch_alter_table('study_trials', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_trials_participant_id'))
        batch_op.drop_index(batch_op.f('ix_study_trials_pair_id'))
        batch_op.drop_index(batch_op.f('ix_study_trials_group_id'))

    op.drop_table('study_trials')
    with op.batch_alter_table('study_pairs', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_pairs_study_id'))
        batch_op.drop_index(batch_op.f('ix_study_pairs_comparison_id'))

    op.drop_table('study_pairs')
    with op.batch_alter_table('study_groups', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_groups_participant_id'))

    op.drop_table('study_groups')
    with op.batch_alter_table('study_assets', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_assets_study_id'))

    op.drop_table('study_assets')
    with op.batch_alter_table('study_participants', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_participants_study_id'))

    op.drop_table('study_participants')
    with op.batch_alter_table('study_comparisons', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_comparisons_study_id'))

    op.drop_table('study_comparisons')
    op.drop_table('studies')
