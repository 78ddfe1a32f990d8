"""Plots no other service draws: a batch's loss curves, overlaid."""

import io
from collections import defaultdict

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Batch, FitMetric
from app.services import batches
from app.services.pyplot_lock import log_scale, one_at_a_time

# A legend of more fits than this is unreadable: the rest are drawn, but not named.
LEGEND_FITS = 12


def batch_losses(session: Session, batch: Batch) -> bytes:
    """One PNG with each fit's training loss (solid) and validation loss (dashed, the same
    colour), per iteration; a log scale when every loss is positive."""
    return _batch_losses(session, batch)


@one_at_a_time
def _batch_losses(session: Session, batch: Batch) -> bytes:
    import matplotlib.pyplot as plt  # with the Agg backend: every plot is drawn `one_at_a_time`

    members = batches.fits_of(session, batch)
    ids = [f.id for f in members]
    rows: dict[str, list[FitMetric]] = defaultdict(list)
    if ids:
        query = (
            select(FitMetric).where(FitMetric.fit_id.in_(ids)).order_by(FitMetric.fit_id, FitMetric.iteration)
        )
        for row in session.scalars(query):
            rows[row.fit_id].append(row)
    figure, axis = plt.subplots(figsize=(7, 4))
    colours = plt.get_cmap("tab10" if len(members) <= 10 else "tab20")
    positive = True
    for i, fit in enumerate(members):
        metrics = rows.get(fit.id, [])
        if not metrics:
            continue
        colour = colours(i % colours.N)
        label = (getattr(fit, "name", None) or fit.id[:12]) if i < LEGEND_FITS else None
        axis.plot([r.iteration for r in metrics], [r.train_loss for r in metrics], color=colour, label=label)
        validation = [(r.iteration, r.validation_loss) for r in metrics if r.validation_loss is not None]
        if validation:
            axis.plot(*zip(*validation, strict=True), color=colour, linestyle="--", linewidth=1)
        values = [r.train_loss for r in metrics] + [v for _, v in validation]
        positive = positive and min(values) > 0
    if rows and positive:
        log_scale(axis)
    if not rows:
        axis.text(0.5, 0.5, "no iterations yet", ha="center", va="center", transform=axis.transAxes)
    axis.set_xlabel("iteration")
    axis.set_ylabel("loss (solid: training, dashed: validation)", fontsize=8)
    axis.set_title(f"{getattr(batch, 'name', None) or batch.id}: {len(members)} fits", fontsize=9)
    if rows:
        axis.legend(fontsize=7, loc="upper right", ncol=2 if len(rows) > 6 else 1)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    return buffer.getvalue()
