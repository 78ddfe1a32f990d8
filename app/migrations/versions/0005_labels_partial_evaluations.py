"""labels, partial results, evaluations: names, tags and notes on fits and batches; a cancelled
fit's partial controller; stored evaluations

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17 10:00:00
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

LABELLED = ("batches", "fits")


def upgrade() -> None:
    for table in LABELLED:
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.add_column(sa.Column("name", sa.String(length=200), nullable=True))
            batch_op.add_column(sa.Column("notes", sa.Text(), server_default="", nullable=False))
    for table, owner, owners in (("batch_tags", "batch_id", "batches"), ("fit_tags", "fit_id", "fits")):
        op.create_table(
            table,
            sa.Column(owner, sa.String(length=40), nullable=False),
            sa.Column("tag", sa.String(length=64), nullable=False),
            sa.ForeignKeyConstraint([owner], [f"{owners}.id"], ondelete="CASCADE"),
            sa.PrimaryKeyConstraint(owner, "tag"),
        )
        op.create_index(op.f(f"ix_{table}_tag"), table, ["tag"], unique=False)
    with op.batch_alter_table("fit_results", schema=None) as batch_op:
        batch_op.add_column(sa.Column("partial", sa.Boolean(), server_default=sa.false(), nullable=False))
    op.create_table(
        "evaluations",
        sa.Column("id", sa.String(length=40), nullable=False),
        sa.Column("tenant_id", sa.String(length=40), nullable=False),
        sa.Column("fit_id", sa.String(length=40), nullable=True),
        sa.Column("request", sa.JSON(), nullable=False),
        sa.Column("result", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["fit_id"], ["fits.id"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["tenant_id"], ["tenants.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
    )
    op.create_index(op.f("ix_evaluations_fit_id"), "evaluations", ["fit_id"], unique=False)
    op.create_index(op.f("ix_evaluations_tenant_id"), "evaluations", ["tenant_id"], unique=False)


def downgrade() -> None:
    op.drop_index(op.f("ix_evaluations_tenant_id"), table_name="evaluations")
    op.drop_index(op.f("ix_evaluations_fit_id"), table_name="evaluations")
    op.drop_table("evaluations")
    with op.batch_alter_table("fit_results", schema=None) as batch_op:
        batch_op.drop_column("partial")
    for table in ("fit_tags", "batch_tags"):
        op.drop_index(op.f(f"ix_{table}_tag"), table_name=table)
        op.drop_table(table)
    for table in LABELLED:
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.drop_column("notes")
            batch_op.drop_column("name")
