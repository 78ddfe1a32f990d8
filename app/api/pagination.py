"""Opaque page tokens (an offset, base64) and the page-size rule shared by every list."""

import base64

from app.api.problems import Problem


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


def page(rows: list, offset: int, page_size: int) -> tuple[list, str | None]:
    """rows were fetched with limit page_size + 1: the extra one says whether more follow."""
    more = len(rows) > page_size
    return rows[:page_size], encode(offset + page_size) if more else None
