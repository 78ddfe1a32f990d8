"""Opaque page tokens (an offset, base64) and the page-size rule shared by every list."""

import base64
from typing import TypeVar

from sqlalchemy import Select
from sqlalchemy.orm import Session

from app.api.problems import Problem
from app.core.config import Settings

Row = TypeVar("Row")
MAX_OFFSET = 2**31 - 1  # far past any listing here, and an offset every database takes


def encode(offset: int) -> str:
    return base64.urlsafe_b64encode(str(offset).encode()).decode()


def decode(token: str | None) -> int:
    """The offset of a token `encode` wrote; any other string (another spelling of the same
    number, an offset no database takes) is refused."""
    if not token:
        return 0
    try:
        text = base64.urlsafe_b64decode(token.encode("ascii")).decode("ascii")
    except (ValueError, UnicodeError):  # binascii.Error is a ValueError
        text = ""
    digits_ok = text.isdigit() and len(text) <= len(str(MAX_OFFSET))  # int() of it is cheap
    if not (digits_ok and int(text) <= MAX_OFFSET and encode(int(text)) == token):
        raise Problem(422, "Invalid request", "page_token is not a token this service issued", "page_token")
    offset = int(text)
    return offset


def fetch(
    session: Session, query: Select[Row], page_size: int | None, page_token: str | None, settings: Settings
) -> tuple[list[Row], str | None]:
    """One page of an ordered query, and the token of the next page (None on the last)."""
    size = min(page_size or settings.page_size_default, settings.page_size_max)
    offset = decode(page_token)
    rows = list(session.scalars(query.offset(offset).limit(size + 1)))  # one extra: do more follow?
    return rows[:size], encode(offset + size) if len(rows) > size else None
