"""The API's answers built from the models (the shapes both a route and its neighbours return)."""

from sqlalchemy.orm import Session

from app.models import Batch, Dataset, Fit, FitState
from app.schemas import BatchOut, DatasetOut, FitOut, Progress
from app.services import batches


def fit_out(fit: Fit) -> FitOut:
    return FitOut(
        id=fit.id,
        state=FitState(fit.state),
        layer=fit.layer,
        dataset_id=fit.dataset_id,
        batch_id=fit.batch_id,
        progress=Progress(iteration=fit.iteration, total=fit.total),
        attempts=fit.attempts,
        max_attempts=fit.max_attempts,
        error=fit.error,
        spec=fit.spec,
        created_at=fit.created_at,
        started_at=fit.started_at,
        finished_at=fit.finished_at,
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


def batch_out(session: Session, batch: Batch) -> BatchOut:
    members = batches.fits_of(session, batch)
    counts = batches.state_counts(f.state for f in members)
    return BatchOut(
        id=batch.id, created_at=batch.created_at, counts=counts, fits=[fit_out(f) for f in members]
    )
