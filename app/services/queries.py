"""What the fit listing filters and sorts by: a final metric, a spec field, or a column.

A filter is `FIELD OP VALUE` (OP one of = != < <= > >=), a sort a FIELD with `-` for descending.
FIELD is a metric kept in a column (`app.metrics.FILTERABLE`), `spec.PATH` for a number or a word
of the spec (`spec.seed`, `spec.optimizer.lr`, `spec.layer`), or one of `COLUMNS` (`created_at`
compared with an ISO 8601 time by any operator, the others words by = and !=). A metric a fit
does not have yet (null) matches no filter and sorts last either way.
"""

import math
import re
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, get_args, get_origin

from pydantic import BaseModel
from sqlalchemy import ColumnElement, Select, func, select
from sqlalchemy.orm import InstrumentedAttribute
from sqlalchemy.sql.elements import KeyedColumnElement

from app.metrics import ABOUT, FILTERABLE, Metric, Stored
from app.models import Fit, FitMetric, FitResult
from app.services.errors import InvalidError
from robustlqr.imitation import FitSpec

COLUMNS = ("created_at", "name", "state", "layer")
# The most of each a listing takes: a fit or batch carries at most 20 tags (app.schemas.Tags), so
# more could match nothing; and each filter is a subquery, which the database plans together.
MOST_TAGS = 20
MOST_FILTERS = 20
FILTER = re.compile(r"^\s*(?P<field>[A-Za-z_][\w.]*)\s*(?P<op><=|>=|!=|=|<|>)\s*(?P<value>.*?)\s*$")


@dataclass(frozen=True)
class FieldExpression:
    expression: ColumnElement[Any]
    numeric: bool
    temporal: bool = False  # a time: compared with an ISO 8601 time, by any operator


def _last_metric(column: KeyedColumnElement[Any]) -> ColumnElement[Any]:
    """The value at the fit's last recorded iteration."""
    return (
        select(column)
        .where(FitMetric.fit_id == Fit.id)
        .order_by(FitMetric.iteration.desc())
        .limit(1)
        .scalar_subquery()
    )


def _result(column: KeyedColumnElement[Any]) -> ColumnElement[Any]:
    return select(column).where(FitResult.fit_id == Fit.id).scalar_subquery()


def _bare(annotation: Any) -> Any:
    """The type a field holds: without `| None` and `Annotated[...]`'s constraints."""
    while True:
        if get_origin(annotation) in (typing.Union, types.UnionType):  # T | None
            annotation = next(a for a in get_args(annotation) if a is not type(None))
        elif get_origin(annotation) is typing.Annotated:
            annotation = get_args(annotation)[0]
        else:
            return annotation


def _spec_leaf(path: list[str], where: str) -> type:
    """The type of the spec field at `path` (a number or a word), or InvalidError."""
    model: type[BaseModel] = FitSpec
    for i, name in enumerate(path):
        if name not in model.model_fields:
            raise InvalidError(f"{where}: the spec has no field {'.'.join(path[: i + 1])}", where)
        annotation = _bare(model.model_fields[name].annotation)
        if isinstance(annotation, type) and issubclass(annotation, BaseModel) and i < len(path) - 1:
            model = annotation
            continue
        if i == len(path) - 1:
            if annotation in (int, float):
                return float
            if annotation is str or get_origin(annotation) is typing.Literal:
                return str
        break
    raise InvalidError(f"{where}: spec.{'.'.join(path)} is not a number or a word of the spec", where)


def field(name: str, where: str) -> FieldExpression:
    if name in FILTERABLE:
        if ABOUT[Metric(name)].stored is Stored.LAST_ITERATION:
            return FieldExpression(_last_metric(getattr(FitMetric, name)), numeric=True)
        return FieldExpression(_result(getattr(FitResult, name)), numeric=True)
    if name in COLUMNS:
        return FieldExpression(getattr(Fit, name), numeric=False, temporal=name == "created_at")
    if name.startswith("spec."):
        path = name.removeprefix("spec.").split(".")
        leaf = _spec_leaf(path, where)
        value = Fit.spec[tuple(path)]
        return FieldExpression(
            value.as_float() if leaf is float else value.as_string(), numeric=leaf is float
        )
    known = ", ".join((*FILTERABLE, *COLUMNS, "spec.<field>"))
    raise InvalidError(f"{where}: {name!r} is not a field to {where} by (one of {known})", where)


def with_every_tag(
    owner: InstrumentedAttribute[str],
    tag_owner: InstrumentedAttribute[str],
    tag: InstrumentedAttribute[str],
    tags: Sequence[str],
) -> ColumnElement[bool] | None:
    """The condition that the row of `owner` (Fit.id, Batch.id) carries each of `tags` in the
    table of (`tag_owner`, `tag`); None for no tags. One grouped subquery whatever the count: a
    subquery per tag made PostgreSQL's planner take 8 s at 100 tags and over 40 s at 200."""
    wanted = sorted(set(tags))
    if len(wanted) > MOST_TAGS:
        raise InvalidError(f"tag: at most {MOST_TAGS} tags, not {len(wanted)}", "tag")
    if not wanted:
        return None
    carrying = (
        select(tag_owner).where(tag.in_(wanted)).group_by(tag_owner).having(func.count() == len(wanted))
    )
    return owner.in_(carrying)


def where(filters: Sequence[str]) -> list[ColumnElement[bool]]:
    """The conditions of `FIELD OP VALUE` filters (all must hold)."""
    if len(filters) > MOST_FILTERS:
        raise InvalidError(f"filter: at most {MOST_FILTERS} filters, not {len(filters)}", "filter")
    conditions = []
    for text in filters:
        match = FILTER.match(text)
        if match is None:
            raise InvalidError(f"filter: {text!r} is not FIELD OP VALUE (OP: = != < <= > >=)", "filter")
        found = field(match["field"], "filter")
        value: Any = match["value"]
        if found.numeric:
            try:
                value = float(value)
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                detail = f"filter: {match['field']} is compared with a finite number, not {match['value']!r}"
                raise InvalidError(detail, "filter")
        elif found.temporal:
            value = _time(match["field"], match["value"])
        elif match["op"] not in ("=", "!="):
            raise InvalidError(f"filter: {match['field']} is a word: compare it with = or !=", "filter")
        column = found.expression
        conditions.append(
            {
                "=": column == value,
                "!=": column != value,
                "<": column < value,
                "<=": column <= value,
                ">": column > value,
                ">=": column >= value,
            }[match["op"]]
        )
    return conditions


def _time(name: str, text: str) -> datetime:
    """An ISO 8601 time (UTC when it names no zone), or InvalidError."""
    try:
        value = datetime.fromisoformat(text)
        # In UTC now, as the database compares it: 9999-12-31T23:59:59-05:00 is past year 9999
        # there (it was a 500).
        return value.astimezone(UTC) if value.tzinfo is not None else value.replace(tzinfo=UTC)
    except (ValueError, OverflowError):
        detail = (
            f"filter: {name} is compared with an ISO 8601 time between years 1 and 9999 in UTC"
            f" (2026-12-23T10:00:00Z), not {text!r}"
        )
        raise InvalidError(detail, "filter") from None


def ordered(query: Select[Any], sort: str) -> Select[Any]:
    """The query in `sort` order (`-` first: descending), nulls last, then oldest first."""
    descending = sort.startswith("-")
    found = field(sort.removeprefix("-"), "sort").expression
    key = found.desc() if descending else found.asc()
    return query.order_by(key.nulls_last(), Fit.created_at, Fit.id)
