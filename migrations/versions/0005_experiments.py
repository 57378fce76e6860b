"""experiments: an experiment's request and its jobs (run, variant, seed of each)

Revision ID: 0005_experiments
Revises: 0004_study_crowd
Create Date: 2026-12-14
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from server.core.db import UTCDateTime


revision = '0005_experiments'
down_revision = '0004_study_crowd'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('experiments',
    sa.Column('id', sa.String(length=36), nullable=False),
    sa.Column('name', sa.String(length=255), nullable=False),
    sa.Column('spec', sa.JSON(), nullable=False),
    sa.Column('skipped', sa.JSON(), nullable=False),
    sa.Column('clip_model', sa.String(length=1024), nullable=False),
    sa.Column('idempotency_key', sa.String(length=255), nullable=True),
    sa.Column('request_hash', sa.String(length=64), nullable=True),
    sa.Column('cancel_requested', sa.Boolean(), nullable=False),
    sa.Column('study_id', sa.String(length=36), nullable=True),
    sa.Column('created_at', UTCDateTime(), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_experiments')),
    sa.UniqueConstraint('idempotency_key', name=op.f('uq_experiments_idempotency_key')),
    sa.UniqueConstraint('study_id', name=op.f('uq_experiments_study_id'))
    )
    op.create_table('experiment_jobs',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('experiment_id', sa.String(length=36), nullable=False),
    sa.Column('job_id', sa.String(length=36), nullable=False),
    sa.Column('run', sa.Integer(), nullable=False),
    sa.Column('variant', sa.String(length=255), nullable=False),
    sa.Column('variant_index', sa.Integer(), nullable=False),
    sa.Column('seed', sa.Integer(), nullable=False),
    sa.Column('content_key', sa.String(length=64), nullable=False),
    sa.Column('reused', sa.Boolean(), nullable=False),
    sa.ForeignKeyConstraint(['experiment_id'], ['experiments.id'], name=op.f('fk_experiment_jobs_experiment_id_experiments'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['job_id'], ['jobs.id'], name=op.f('fk_experiment_jobs_job_id_jobs'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_experiment_jobs')),
    sa.UniqueConstraint('experiment_id', 'run', 'variant', 'seed', name='uq_experiment_jobs_cell')
    )
    with op.batch_alter_table('experiment_jobs', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_experiment_jobs_content_key'), ['content_key'], unique=False)
        batch_op.create_index(batch_op.f('ix_experiment_jobs_experiment_id'), ['experiment_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_experiment_jobs_job_id'), ['job_id'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('experiment_jobs', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_experiment_jobs_job_id'))
        batch_op.drop_index(batch_op.f('ix_experiment_jobs_experiment_id'))
        batch_op.drop_index(batch_op.f('ix_experiment_jobs_content_key'))

    op.drop_table('experiment_jobs')
    op.drop_table('experiments')
