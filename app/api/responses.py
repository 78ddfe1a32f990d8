"""The API's answers built from the models (the shapes both a route and its neighbours return)."""

from collections.abc import Sequence
from typing import cast

from sqlalchemy.orm import Session

from app.models import Batch, Dataset, Fit, FitState
from app.schemas import BatchDetail, BatchOut, DatasetOut, FitOut, Progress, StateCounts
from app.services import batches, fits
from robustlqr.imitation import FitSpec
from robustlqr.params import Layer


def fit_outs(session: Session, listed: Sequence[Fit]) -> list[FitOut]:
    """Fits loaded without their tag objects (`fits.without_tag_objects`), their tags read in
    one query."""
    tags = fits.tags_of(session, [f.id for f in listed])
    return [fit_out(f, tags[f.id]) for f in listed]


def fit_out(fit: Fit, tags: list[str] | None = None) -> FitOut:
    """`tags`: the fit's, when it was loaded without them (`fit_outs`)."""
    return FitOut(
        id=fit.id,
        name=fit.name,
        tags=fit.tags if tags is None else tags,
        notes=fit.notes,
        state=FitState(fit.state),
        layer=cast(Layer, fit.layer),
        dataset_id=fit.dataset_id,
        batch_id=fit.batch_id,
        progress=Progress(iteration=fit.iteration, total=fit.total, phase=fit.phase),
        attempts=fit.attempts,
        max_attempts=fit.max_attempts,
        error=fit.error,
        spec=FitSpec.model_validate(fit.spec),
        created_at=fit.created_at,
        started_at=fit.started_at,
        finished_at=fit.finished_at,
        duration_seconds=fits.duration_seconds(fit),
    )


def dataset_out(dataset: Dataset) -> DatasetOut:
    return DatasetOut(
        id=dataset.id,
        name=dataset.name,
        n=dataset.n,
        m=dataset.m,
        trajectory_count=dataset.trajectory_count,
        lengths=dataset.lengths,
        has_ground_truth=dataset.ground_truth is not None,
        created_at=dataset.created_at,
    )


def batch_outs(session: Session, listed: Sequence[Batch]) -> list[BatchOut]:
    """The batches with their fits counted by state (one query for all)."""
    counts = batches.counts_of(session, [batch.id for batch in listed])
    return [
        BatchOut(
            id=batch.id,
            name=batch.name,
            tags=batch.tags,
            notes=batch.notes,
            created_at=batch.created_at,
            counts=StateCounts(**counts[batch.id]),
            fit_count=sum(counts[batch.id].values()),
        )
        for batch in listed
    ]


def batch_detail(session: Session, batch: Batch) -> BatchDetail:
    (out,) = batch_outs(session, [batch])
    return BatchDetail(**dict(out), fits=fit_outs(session, batches.fits_of(session, batch)))
