"""study app for a real crowd: study status, leases, platforms; per-trial mesh names; pair
contexts; participants' platform ids, preview flag and enrolment address hash

Revision ID: 0004_study_crowd
Revises: 0003_scene_labels_provenance
Create Date: 2026-12-14
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from server.core.db import UTCDateTime


revision = '0004_study_crowd'
down_revision = '0003_scene_labels_provenance'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('studies', schema=None) as batch_op:
        batch_op.add_column(sa.Column('status', sa.String(length=16), nullable=False, server_default='open'))
        batch_op.add_column(sa.Column('lease_minutes', sa.Integer(), nullable=False, server_default='60'))
        batch_op.add_column(sa.Column('platform', sa.String(length=16), nullable=False, server_default='none'))
        batch_op.add_column(sa.Column('completion_url', sa.Text(), nullable=True))
        batch_op.add_column(sa.Column('return_url', sa.Text(), nullable=True))
    with op.batch_alter_table('study_pairs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('context_key', sa.String(length=64), nullable=True))
        batch_op.create_unique_constraint('uq_study_pairs_context', ['comparison_id', 'context_key'])
    with op.batch_alter_table('study_participants', schema=None) as batch_op:
        batch_op.add_column(sa.Column('platform_study_id', sa.String(length=255), nullable=True))
        batch_op.add_column(sa.Column('platform_session_id', sa.String(length=255), nullable=True))
        batch_op.add_column(sa.Column('is_preview', sa.Boolean(), nullable=False, server_default=sa.false()))
        batch_op.add_column(sa.Column('enrol_address', sa.String(length=64), nullable=True))
        batch_op.create_index(batch_op.f('ix_study_participants_enrol_address'), ['enrol_address'], unique=False)
    with op.batch_alter_table('study_groups', schema=None) as batch_op:
        batch_op.add_column(sa.Column('lease_expires_at', UTCDateTime(), nullable=True))
    with op.batch_alter_table('study_trials', schema=None) as batch_op:
        batch_op.add_column(sa.Column('token_original', sa.String(length=32), nullable=True))
        batch_op.add_column(sa.Column('token_left', sa.String(length=32), nullable=True))
        batch_op.add_column(sa.Column('token_right', sa.String(length=32), nullable=True))
        batch_op.create_unique_constraint('uq_study_trials_token_original', ['token_original'])
        batch_op.create_unique_constraint('uq_study_trials_token_left', ['token_left'])
        batch_op.create_unique_constraint('uq_study_trials_token_right', ['token_right'])


def downgrade() -> None:
    with op.batch_alter_table('study_trials', schema=None) as batch_op:
        batch_op.drop_constraint('uq_study_trials_token_right', type_='unique')
        batch_op.drop_constraint('uq_study_trials_token_left', type_='unique')
        batch_op.drop_constraint('uq_study_trials_token_original', type_='unique')
        batch_op.drop_column('token_right')
        batch_op.drop_column('token_left')
        batch_op.drop_column('token_original')
    with op.batch_alter_table('study_groups', schema=None) as batch_op:
        batch_op.drop_column('lease_expires_at')
    with op.batch_alter_table('study_participants', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_participants_enrol_address'))
        batch_op.drop_column('enrol_address')
        batch_op.drop_column('is_preview')
        batch_op.drop_column('platform_session_id')
        batch_op.drop_column('platform_study_id')
    with op.batch_alter_table('study_pairs', schema=None) as batch_op:
        batch_op.drop_constraint('uq_study_pairs_context', type_='unique')
        batch_op.drop_column('context_key')
    with op.batch_alter_table('studies', schema=None) as batch_op:
        batch_op.drop_column('return_url')
        batch_op.drop_column('platform')
        batch_op.drop_column('completion_url')
        batch_op.drop_column('lease_minutes')
        batch_op.drop_column('status')
