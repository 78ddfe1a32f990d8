"""warning codes: a stored fit's warnings become {code, message} objects

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-23 21:00:00
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

# How each warning the engine writes begins, and its code: those written before codes existed,
# and (so that a downgrade and an upgrade give back what was there) those written since. A
# message that matches none (none should) keeps its words under "unclassified".
PREFIXES = (
    ("on the ", "worse_than_candidate"),
    ("the validation loss diverged", "diverged"),
    ("the training loss diverged", "diverged"),
    ("not converged", "not_converged"),
    ("the actions are clipped", "saturated_actions"),
    ("the expert appears to act", "delayed_expert"),
    ("the recorded states appear", "noisy_states"),
    ("the demonstrations do not identify", "not_identifiable"),
    ("no gain is robustly stabilising", "confidence_set_shrunk"),
    ("the learned gain's", "worse_than_candidate"),
    ("the learned gain destabilises the model identified", "destabilises_identified_model"),
    ("the learned gain destabilises the fit's own model", "destabilises_own_model"),
    ("the gain has no certificate", "no_certificate_over_fit_set"),
    ("the certificate of the gain", "certificate_failed"),
    ("the gain is the initial one", "gain_unmoved"),
)

results = sa.table("fit_results", sa.column("fit_id", sa.String), sa.column("warnings", sa.JSON))


def code_of(message: str) -> str:
    return next((code for prefix, code in PREFIXES if message.startswith(prefix)), "unclassified")


def _rewrite(convert) -> None:  # type: ignore[no-untyped-def]
    connection = op.get_bind()
    for fit_id, warnings in connection.execute(sa.select(results.c.fit_id, results.c.warnings)).all():
        new = [convert(w) for w in warnings or []]
        if new != warnings:
            connection.execute(results.update().where(results.c.fit_id == fit_id).values(warnings=new))


def upgrade() -> None:
    _rewrite(lambda w: w if isinstance(w, dict) else {"code": code_of(w), "message": w})


def downgrade() -> None:
    _rewrite(lambda w: w["message"] if isinstance(w, dict) else w)
