"""Datasets: demonstrations stored once, fitted many times."""

from sqlalchemy import Select, delete, func, select
from sqlalchemy.orm import Session

from app.core.config import Settings
from app.models import ACTIVE_STATES, Dataset, DatasetTrajectory, Fit, Tenant
from app.schemas import GroundTruth, TrajectoryIn
from app.services import validation
from app.services.errors import ConflictError
from app.services.ownership import Lock, owned


def owned_dataset(
    session: Session, tenant: Tenant, dataset_id: str, field: str | None = None, lock: Lock | None = None
) -> Dataset:
    return owned(session, tenant, Dataset, dataset_id, "dataset", field, lock)


def store(
    session: Session,
    tenant: Tenant,
    name: str,
    trajectories: list[TrajectoryIn],
    truth: GroundTruth | None,
    settings: Settings,
) -> Dataset:
    """Validate and add (not commit) a dataset with its trajectories."""
    n, m, lengths = validation.trajectories(trajectories, settings)
    if truth is not None:
        validation.ground_truth(truth, n, m)
    dataset = Dataset(
        tenant_id=tenant.id,
        name=name,
        n=n,
        m=m,
        trajectory_count=len(trajectories),
        lengths=lengths,
        ground_truth=truth.model_dump() if truth is not None else None,
    )
    session.add(dataset)
    session.flush()
    session.add_all(
        DatasetTrajectory(dataset_id=dataset.id, position=i, states=t.states, actions=t.actions)
        for i, t in enumerate(trajectories)
    )
    return dataset


def listing(tenant: Tenant) -> Select[Dataset]:
    """The tenant's datasets, newest first (as fits are listed): past a page, the newest are
    the ones a caller is looking for."""
    return (
        select(Dataset)
        .where(Dataset.tenant_id == tenant.id)
        .order_by(Dataset.created_at.desc(), Dataset.id.desc())
    )


def trajectories_of(dataset: Dataset) -> Select[DatasetTrajectory]:
    """The dataset's trajectories in the order they were given."""
    return (
        select(DatasetTrajectory)
        .where(DatasetTrajectory.dataset_id == dataset.id)
        .order_by(DatasetTrajectory.position)
    )


def remove(session: Session, tenant: Tenant, dataset_id: str) -> None:
    """Delete the dataset with its trajectories and its finished fits (their results too);
    refused while a fit on it is queued or running (cancel those first)."""
    owned_dataset(session, tenant, dataset_id, lock="update")  # after fits being added to it
    active = session.scalar(
        select(func.count()).where(Fit.dataset_id == dataset_id, Fit.state.in_(ACTIVE_STATES))
    )
    if active:
        raise ConflictError(f"{active} fits on the dataset are queued or running: cancel them first")
    session.execute(delete(Dataset).where(Dataset.id == dataset_id))
    session.commit()
