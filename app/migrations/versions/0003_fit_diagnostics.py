"""fit diagnostics: the identification, baselines and warnings beside a fit's result

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15 21:45:00
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Results stored before this revision have neither: the API answers an empty list and null.
    with op.batch_alter_table("fit_results", schema=None) as batch_op:
        batch_op.add_column(sa.Column("warnings", sa.JSON(), nullable=False, server_default="[]"))
        batch_op.add_column(sa.Column("diagnostics", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("fit_results", schema=None) as batch_op:
        batch_op.drop_column("diagnostics")
        batch_op.drop_column("warnings")
