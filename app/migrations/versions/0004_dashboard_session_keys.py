"""dashboard session keys: the key a dashboard session signed in with, so that revoking it ends them

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17 10:00:00
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

# PostgreSQL's own name for the constraint, as the unnamed ones of earlier revisions got; named
# here because SQLite's copy of the table needs a name to drop it by on the way down.
FOREIGN_KEY = "dashboard_sessions_api_key_id_fkey"


def upgrade() -> None:
    # Which key signed in a session was not recorded before: its users sign in again.
    op.execute(sa.text("DELETE FROM dashboard_sessions"))
    with op.batch_alter_table("dashboard_sessions", schema=None) as batch_op:
        batch_op.add_column(sa.Column("api_key_id", sa.String(length=40), nullable=False))
        batch_op.create_foreign_key(FOREIGN_KEY, "api_keys", ["api_key_id"], ["id"], ondelete="CASCADE")
        batch_op.create_index(batch_op.f("ix_dashboard_sessions_api_key_id"), ["api_key_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("dashboard_sessions", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_dashboard_sessions_api_key_id"))
        batch_op.drop_constraint(FOREIGN_KEY, type_="foreignkey")
        batch_op.drop_column("api_key_id")
