"""fit phases: what a running fit is doing and when it last showed progress, for the watchdog

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-25 00:00:00
"""

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("fits") as table:
        table.add_column(sa.Column("phase", sa.String(length=100), nullable=True))
        table.add_column(sa.Column("progressed_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("fits") as table:
        table.drop_column("progressed_at")
        table.drop_column("phase")
