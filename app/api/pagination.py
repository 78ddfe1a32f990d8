"""Opaque page tokens (an offset, base64) and the page-size rule shared by every list."""

import base64
from typing import TypeVar

from sqlalchemy import Select
from sqlalchemy.orm import Session

from app.api.problems import Problem
from app.core.config import Settings

Row = TypeVar("Row")


def encode(offset: int) -> str:
    return base64.urlsafe_b64encode(str(offset).encode()).decode()


def decode(token: str | None) -> int:
    if not token:
        return 0
    try:
        offset = int(base64.urlsafe_b64decode(token.encode()).decode())
    except (ValueError, UnicodeDecodeError):
        raise Problem(
            422, "Invalid request", "page_token is not a token this service issued", "page_token"
        ) from None
    if offset < 0:
        raise Problem(422, "Invalid request", "page_token is not a token this service issued", "page_token")
    return offset


def fetch(
    session: Session, query: Select[Row], page_size: int | None, page_token: str | None, settings: Settings
) -> tuple[list[Row], str | None]:
    """One page of an ordered query, and the token of the next page (None on the last)."""
    size = min(page_size or settings.page_size_default, settings.page_size_max)
    offset = decode(page_token)
    rows = list(session.scalars(query.offset(offset).limit(size + 1)))  # one extra: do more follow?
    return rows[:size], encode(offset + size) if len(rows) > size else None
