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

    def __reduce__(self) -> tuple[object, ...]:
        # Raised in an evaluation's process and re-raised in the API's: pickled with its
        # attributes (the default rebuilds it from `args` alone and would lose `field`).
        return _rebuilt, (type(self), self.args, self.__dict__)

    def within(self, position: str) -> "ServiceError":
        """The same error about an item of a list (`fits[3]`): its field and detail located there."""
        located = copy.copy(self)
        located.field = f"{position}.{self.field}" if self.field else position
        located.detail = f"{position}: {self.detail}"
        located.args = (located.detail,)
        return located


def _rebuilt(
    kind: type[ServiceError], args: tuple[object, ...], attributes: dict[str, object]
) -> ServiceError:
    error = kind.__new__(kind)
    error.args = args
    error.__dict__.update(attributes)
    return error


class InvalidError(ServiceError):
    """The request's values do not fit together or break a limit."""


class NotFoundError(ServiceError):
    """No such object for this tenant (another tenant's is not found alike)."""

    title = "Not found"


class ConflictError(ServiceError):
    """The object's state does not allow the operation."""

    title = "Conflict"


class RetryLaterError(ServiceError):
    """Refused for now, for want of room; the client may retry after `retry_after_seconds`."""

    def __init__(self, detail: str, retry_after_seconds: int = 1, title: str | None = None):
        super().__init__(detail, None, title)
        self.retry_after_seconds = retry_after_seconds


class QueueFullError(RetryLaterError):
    """The tenant has as many queued fits as it may."""

    title = "Too many queued fits"


class BusyError(RetryLaterError):
    """The service has no room for the work now (its evaluation processes are all taken)."""

    title = "Service unavailable"


class TooManyError(RetryLaterError):
    """The tenant has as many of these open or running as it may (event streams, evaluations)."""

    title = "Too many requests"
