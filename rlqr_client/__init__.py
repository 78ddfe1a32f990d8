"""A Python client of the rlqr service, for notebooks and scripts.

    from rlqr_client import Client, FitFailed

    with Client("http://127.0.0.1:8000") as client:
        fit = client.submit(dataset_id, layer="dare", iterations=50)
        fit = client.wait(fit["id"])
        print(client.controller(fit["id"])["K"])

`Client` (rlqr_client.client) has a method per operation of the API; what they return is typed
in `rlqr_client.models`; what they raise is in `rlqr_client.errors`; the key is found by
`resolve_key` (rlqr_client.keys). The package needs httpx, tqdm and platformdirs only.
"""

from rlqr_client.client import DEFAULT_URL, Client, __version__, default_url
from rlqr_client.errors import (
    BadRequest,
    Conflict,
    ConnectionFailed,
    FitCancelled,
    FitEnded,
    FitFailed,
    Invalid,
    KeyNotFound,
    NotFound,
    NoWorkerError,
    NoWorkerWarning,
    ProblemError,
    RateLimited,
    RlqrError,
    TooLarge,
    Unauthorized,
    Unavailable,
    WaitTimeout,
)
from rlqr_client.keys import config_key_file, resolve_key

__all__ = [
    "DEFAULT_URL",
    "BadRequest",
    "Client",
    "Conflict",
    "ConnectionFailed",
    "FitCancelled",
    "FitEnded",
    "FitFailed",
    "Invalid",
    "KeyNotFound",
    "NoWorkerError",
    "NoWorkerWarning",
    "NotFound",
    "ProblemError",
    "RateLimited",
    "RlqrError",
    "TooLarge",
    "Unauthorized",
    "Unavailable",
    "WaitTimeout",
    "__version__",
    "config_key_file",
    "default_url",
    "resolve_key",
]
