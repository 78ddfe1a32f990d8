"""What a service refuses, by kind; the API maps each kind to its HTTP status."""

import copy


class ServiceError(Exception):
    """A refused operation: a short title, what happened, and the request field at fault."""

    title = "Invalid request"

    def __init__(self, detail: str, field: str | None = None, title: str | None = None):
        super().__init__(detail)
        self.detail, self.field = detail, field
        if title is not None:
            self.title = title

    def within(self, position: str) -> "ServiceError":
        """The same error about an item of a list (`fits[3]`): its field and detail located there."""
        located = copy.copy(self)
        located.field = f"{position}.{self.field}" if self.field else position
        located.detail = f"{position}: {self.detail}"
        located.args = (located.detail,)
        return located


class InvalidError(ServiceError):
    """The request's values do not fit together or break a limit."""


class NotFoundError(ServiceError):
    """No such object for this tenant (another tenant's is not found alike)."""

    title = "Not found"


class ConflictError(ServiceError):
    """The object's state does not allow the operation."""

    title = "Conflict"


class QueueFullError(ServiceError):
    """The tenant has as many queued fits as it may; retry after `retry_after_seconds`."""

    title = "Too many queued fits"

    def __init__(self, detail: str, retry_after_seconds: int = 1, title: str | None = None):
        super().__init__(detail, None, title)
        self.retry_after_seconds = retry_after_seconds
