"""What the dashboard's pages read beside the API's listings: the fits page's form as a fit
selection; a page of fits with their datasets, results and last losses; counts of fits by dataset
and by batch; a fit with all that its page shows.

Only the dashboard reads these (its pages' shapes, not operations the API or the worker share),
so they live here and not in app/services, which they use."""

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.models import Batch, Dataset, Fit, FitAttempt, FitResult, FitState, Tenant
from app.services import batches, datasets, fits
from app.services.errors import InvalidError
from robustlqr.params import LAYERS, Layer


def words(text: str) -> list[str]:
    """A comma- or semicolon-separated field of a form as its items."""
    return [item.strip() for item in text.replace(";", ",").split(",") if item.strip()]


@dataclass(frozen=True)
class FitForm:
    """The fits page's filters and sort as its form and links carry them: every field text, an
    empty one no filter, tags separated by commas and filters by semicolons. Kept as typed, to
    fill the form in again; `selection` reads it as the service's `fits.FitSelection`."""

    state: str = ""
    layer: str = ""
    tags: str = ""
    dataset_id: str = ""
    batch_id: str = ""
    filter: str = ""
    sort: str = "-created_at"

    def parameters(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    def selection(self) -> fits.FitSelection:
        """The fits the form asks for; InvalidError naming the field when its state or layer is
        not one (the menus offer only those, but a link can carry any text)."""
        if self.state and self.state not in set(FitState):
            raise InvalidError(f"state must be one of {', '.join(FitState)}", "state")
        if self.layer and self.layer not in LAYERS:
            raise InvalidError(f"layer must be one of {', '.join(LAYERS)}", "layer")
        return fits.FitSelection(
            state=FitState(self.state) if self.state else None,
            layer=cast(Layer, self.layer) if self.layer else None,
            dataset_id=self.dataset_id or None,
            batch_id=self.batch_id or None,
            tags=tuple(words(self.tags)),
            filters=tuple(f.strip() for f in self.filter.split(";") if f.strip()),
            sort=self.sort or "-created_at",
        )


@dataclass(frozen=True)
class FitRow:
    """One line of a table of fits."""

    fit: Fit
    dataset_name: str | None
    result: FitResult | None
    losses: fits.Losses


@dataclass(frozen=True)
class FitDetail:
    """All that a fit's page shows of it."""

    fit: Fit
    dataset: Dataset
    batch: Batch | None
    result: FitResult | None
    attempts: list[FitAttempt]
    losses: fits.Losses
    duration_seconds: float | None

    @property
    def controller_exists(self) -> bool:
        """A result is stored once the fit has succeeded, or was cancelled after an iteration
        (a partial controller)."""
        return self.result is not None


def choices(session: Session, tenant: Tenant, limit: int = 200) -> tuple[list[Dataset], list[Batch]]:
    """The tenant's newest datasets and batches, for the fits page's filter menus."""
    recent_datasets = list(session.scalars(datasets.listing(tenant).limit(limit)))
    recent_batches = list(
        session.scalars(batches.listing(tenant, sort=batches.BatchSort.NEWEST).limit(limit))
    )
    return recent_datasets, recent_batches


def fit_rows(session: Session, page: Sequence[Fit]) -> list[FitRow]:
    """The page's fits with their datasets' names, their results and their last losses (three
    queries for the page, not three per fit)."""
    ids = [f.id for f in page]
    dataset_ids = {f.dataset_id for f in page}
    names: dict[str, str] = {}
    if dataset_ids:
        query = select(Dataset.id, Dataset.name).where(Dataset.id.in_(dataset_ids))
        names = {dataset_id: name for dataset_id, name in session.execute(query)}
    results = (
        {r.fit_id: r for r in session.scalars(select(FitResult).where(FitResult.fit_id.in_(ids)))}
        if ids
        else {}
    )
    losses = fits.last_losses(session, ids)
    return [
        FitRow(f, names.get(f.dataset_id), results.get(f.id), losses.get(f.id, fits.Losses())) for f in page
    ]


def fit_counts(session: Session, column: Any, ids: Iterable[str]) -> dict[str, int]:
    """How many fits have each of the given values of `column` (Fit.dataset_id, Fit.batch_id)."""
    ids = list(ids)
    if not ids:
        return {}
    query = select(column, func.count()).where(column.in_(ids)).group_by(column)
    counted: dict[str, int] = {value: count for value, count in session.execute(query)}
    return {i: counted.get(i, 0) for i in ids}


def fit_detail(session: Session, tenant: Tenant, fit_id: str) -> FitDetail:
    """The tenant's fit with its dataset, batch, result, attempts and last losses."""
    fit = fits.owned_fit(session, tenant, fit_id)
    dataset = datasets.owned_dataset(session, tenant, fit.dataset_id)
    attempts = list(
        session.scalars(select(FitAttempt).where(FitAttempt.fit_id == fit.id).order_by(FitAttempt.attempt))
    )
    return FitDetail(
        fit=fit,
        dataset=dataset,
        batch=session.get(Batch, fit.batch_id) if fit.batch_id else None,
        result=session.get(FitResult, fit.id),
        attempts=attempts,
        losses=fits.last_losses(session, [fit.id]).get(fit.id, fits.Losses()),
        duration_seconds=fits.duration_seconds(fit),
    )
