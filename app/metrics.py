"""A fit's final metrics, named once: the batch summary's fields and its `best_by` (the OpenAPI
document's Metric), the fields the fit listing filters and sorts by, the dashboard's sort menu,
the summary's CSV and the CLI's table all read them from here.

Standard library only: the CLI imports it without loading the service."""

from dataclasses import dataclass
from enum import Enum, StrEnum


class Metric(StrEnum):
    # No docstring: pydantic would make it the OpenAPI description, which app.api.openapi's
    # NAMED_ENUMS gives.
    TRAIN_LOSS = "train_loss"
    VALIDATION_LOSS = "validation_loss"
    WORST_CASE_COST = "worst_case_cost"
    VALIDATION_COST = "validation_cost"
    SPECTRAL_RADIUS = "spectral_radius"
    DURATION_SECONDS = "duration_seconds"


class Stored(Enum):
    """Where a fit's value of a metric is kept, which says how a query reads it."""

    LAST_ITERATION = "the column of its name in the fit's last FitMetric row"
    RESULT = "the column of its name in the fit's FitResult row"
    TIMES = "computed from the fit's started_at and finished_at: no column to filter or sort by"


@dataclass(frozen=True)
class About:
    """What the service says of a metric, and where it keeps it."""

    label: str  # for people: the dashboard's sort menu
    description: str  # for the API: the batch summary's field (SummaryRow)
    stored: Stored


ABOUT = {
    Metric.TRAIN_LOSS: About(
        "training loss", "the training loss at the last iteration recorded", Stored.LAST_ITERATION
    ),
    Metric.VALIDATION_LOSS: About(
        "validation loss", "the validation loss at the last iteration recorded", Stored.LAST_ITERATION
    ),
    Metric.WORST_CASE_COST: About("worst-case cost", "the controller's (see ControllerOut)", Stored.RESULT),
    Metric.VALIDATION_COST: About("validation cost", "the controller's (see ControllerOut)", Stored.RESULT),
    Metric.SPECTRAL_RADIUS: About("spectral radius", "the controller's (see ControllerOut)", Stored.RESULT),
    Metric.DURATION_SECONDS: About("duration", "how long it ran, once finished", Stored.TIMES),
}
# The metrics the fit listing filters and sorts by: those kept in a column.
FILTERABLE = tuple(metric for metric in Metric if ABOUT[metric].stored is not Stored.TIMES)
