"""workers: each worker process's heartbeat and the CLIP model it loaded (or why it could not)

Revision ID: 0006_worker_models
Revises: 0005_experiments
Create Date: 2026-12-14
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from server.core.db import UTCDateTime


revision = '0006_worker_models'
down_revision = '0005_experiments'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('workers',
    sa.Column('name', sa.String(length=255), nullable=False),
    sa.Column('clip_model', sa.String(length=1024), nullable=False),
    sa.Column('model_status', sa.String(length=16), nullable=False),
    sa.Column('model_error', sa.Text(), nullable=True),
    sa.Column('started_at', UTCDateTime(), nullable=False),
    sa.Column('heartbeat_at', UTCDateTime(), nullable=False),
    sa.CheckConstraint("model_status IN ('loading', 'loaded', 'failed')", name=op.f('ck_workers_model_status')),
    sa.PrimaryKeyConstraint('name', name=op.f('pk_workers'))
    )
    with op.batch_alter_table('workers', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_workers_heartbeat_at'), ['heartbeat_at'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('workers', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_workers_heartbeat_at'))

    op.drop_table('workers')
