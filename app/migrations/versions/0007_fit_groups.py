"""fit groups: the key by which a batch's fits are trained side by side by one worker

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-24 00:00:00

Fits queued before this revision have no key and run one at a time, as they did.
"""

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("fits", schema=None) as batch_op:
        batch_op.add_column(sa.Column("group_key", sa.String(length=100), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("fits", schema=None) as batch_op:
        batch_op.drop_column("group_key")
