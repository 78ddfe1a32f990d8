"""What the client raises: every error is an `RlqrError`.

- `ConnectionFailed`: the service could not be reached (or the connection broke); its message is
  one line, `cannot reach URL: REASON`.
- `ProblemError`: the service answered with an error, an RFC 9457 problem+json body. It carries
  `status`, `title`, `detail`, `errors` (the fields at fault, `[{"field", "message"}]`) and the
  whole body as `problem`. Subclasses by status: `BadRequest` (400), `Unauthorized` (401),
  `NotFound` (404), `Conflict` (409), `TooLarge` (413), `Invalid` (422), `RateLimited` (429) and
  `Unavailable` (503), the last two with `retry_after` (seconds, from Retry-After).
- `FitFailed` / `FitCancelled`: `Client.wait` saw the fit end that way; they carry the `fit`.
- `WaitTimeout` (a `TimeoutError`): `Client.wait` gave up; `NoWorkerError`, its subclass, when the
  fit was still queued then (no worker took it).
- `KeyNotFound`: no API key in any of the places `rlqr_client.resolve_key` looks.

The names say what happened (`NotFound`, `FitFailed`), without an `Error` suffix (ruff N818).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rlqr_client.models import FieldErrorJSON, FitJSON


class RlqrError(Exception):
    """Any error of the client."""


class KeyNotFound(RlqrError):  # noqa: N818
    """No API key was given and none was found (the message lists where the client looked)."""


class ConnectionFailed(RlqrError):  # noqa: N818
    """The service at `url` could not be reached, or the connection broke: `reason` says how."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"cannot reach {url}: {reason}")
        self.url, self.reason = url, reason


class ProblemError(RlqrError):
    """An error answer of the service (its problem+json body in `problem`)."""

    def __init__(
        self,
        status: int,
        title: str,
        detail: str,
        errors: list[FieldErrorJSON] | None = None,
        problem: Mapping[str, Any] | None = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        self.status, self.title, self.detail = status, title, detail
        self.errors: list[FieldErrorJSON] = list(errors or [])
        self.problem: dict[str, Any] = dict(problem or {})
        self.headers: dict[str, str] = dict(headers or {})
        super().__init__(self._line())

    def _line(self) -> str:
        """One line: `STATUS TITLE: DETAIL (field: message; ...)`, without repeating the detail."""
        line = f"{self.status} {self.title}" + (f": {self.detail}" if self.detail else "")
        fields = []
        for error in self.errors:
            field, message = str(error.get("field")), str(error.get("message"))
            if message not in self.detail:
                fields.append(f"{field}: {message}")
            elif field not in self.detail:
                fields.append(field)
        if fields:
            line += f" ({'; '.join(fields)})"
        return " ".join(line.split())  # one line whatever the service wrote

    @property
    def fields(self) -> list[str]:
        """The names of the fields at fault (`errors[*].field`)."""
        return [str(e.get("field")) for e in self.errors]


class BadRequest(ProblemError):  # noqa: N818
    """400: the request could not be read."""


class Unauthorized(ProblemError):  # noqa: N818
    """401: no key, or a key that is not (or no longer) valid."""


class NotFound(ProblemError):  # noqa: N818
    """404: no such object for this key's tenant."""


class Conflict(ProblemError):  # noqa: N818
    """409: the object is not in a state that allows this (cancelling a finished fit, ...)."""


class TooLarge(ProblemError):  # noqa: N818
    """413: the body is larger than the service takes."""


class Invalid(ProblemError):  # noqa: N818
    """422: the request is not valid; `errors` names the fields."""


class _RetryLater(ProblemError):  # noqa: N818
    @property
    def retry_after(self) -> float | None:
        """Seconds to wait before retrying (the Retry-After header), if the service said."""
        value = {k.lower(): v for k, v in self.headers.items()}.get("retry-after")
        try:
            return float(value) if value is not None else None
        except ValueError:
            return None


class RateLimited(_RetryLater):  # noqa: N818
    """429: too many requests, or too many queued fits, for this tenant; see `retry_after`."""


class Unavailable(_RetryLater):  # noqa: N818
    """503: the service or its database is busy; see `retry_after`."""


PROBLEM_CLASSES: dict[int, type[ProblemError]] = {
    400: BadRequest,
    401: Unauthorized,
    404: NotFound,
    409: Conflict,
    413: TooLarge,
    422: Invalid,
    429: RateLimited,
    503: Unavailable,
}


class FitEnded(RlqrError):  # noqa: N818
    """A fit ended otherwise than succeeded; `fit` is its last state, `error` its error (or None)."""

    def __init__(self, fit: FitJSON) -> None:
        self.fit, self.error = fit, fit.get("error")
        message = f"the fit {fit['state']}" + (f": {self.error}" if self.error else "")
        super().__init__(f"{message} ({fit['id']})")


class FitFailed(FitEnded):  # noqa: N818
    """`Client.wait`: the fit failed (`error` says why)."""


class FitCancelled(FitEnded):  # noqa: N818
    """`Client.wait`: the fit was cancelled (its partial controller may still be read)."""


class WaitTimeout(RlqrError, TimeoutError):  # noqa: N818
    """`Client.wait` gave up after its timeout; `fit` is the fit as last seen (None for a batch)."""

    def __init__(self, message: str, fit: FitJSON | None = None) -> None:
        super().__init__(message)
        self.fit = fit


class NoWorkerError(WaitTimeout):
    """`Client.wait` gave up while the fit was still queued: no worker took it in time."""


class NoWorkerWarning(UserWarning):
    """Warned by `Client.wait` when a fit stays queued: no worker seems to be taking fits."""
