"""Whether this API process can serve: the database answers, its schema is the one this code
expects (the migrations at head), and a worker has been seen lately (their heartbeats)."""

import threading
import time
from dataclasses import dataclass
from datetime import timedelta
from functools import cache

from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy.exc import SQLAlchemyError

from app import fit_queue
from app.core.config import Settings
from app.core.security import tenant_for_key
from app.db import Database
from app.migrate import alembic_config
from app.models import now


@dataclass(frozen=True)
class Check:
    ok: bool
    detail: str


@cache
def head_revision() -> str | None:
    """The newest migration this code carries."""
    return ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()


def key_is_valid(database: Database, key: str) -> bool | None:
    """Whether `key` is a tenant's (the checks' details are told only to one); None where the
    database cannot say."""
    try:
        with database.session() as session:
            return tenant_for_key(session, key) is not None
    except SQLAlchemyError:
        return None


class RecentReadiness:
    """`readiness`, computed at most once per `seconds` per API process, however many probes
    ask (2,000 unthrottled requests from 20 clients took an authenticated GET from 4.9 to 147
    ms median when each read the database)."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.lock = threading.Lock()
        self.checked: tuple[float, dict[str, Check]] | None = None

    def __call__(self, database: Database, settings: Settings) -> dict[str, Check]:
        with self.lock:
            if self.checked is None or time.monotonic() - self.checked[0] >= self.seconds:
                self.checked = (time.monotonic(), readiness(database, settings))
            return self.checked[1]


def readiness(database: Database, settings: Settings) -> dict[str, Check]:
    """Each check by name (database, migrations, workers); the service is ready when all are ok."""
    head = head_revision()
    unknown = Check(False, "not known until the checks before it pass")
    try:
        with database.engine.connect() as connection:
            revision = MigrationContext.configure(connection).get_current_revision()
    except SQLAlchemyError as error:
        unreachable = Check(False, f"the database did not answer ({type(error).__name__})")
        return {"database": unreachable, "migrations": unknown, "workers": unknown}
    answers = Check(True, "answers")
    if revision != head:
        behind = Check(
            False, f"at {revision}, this code expects {head} (rlqr serve migrates it as it starts)"
        )
        return {"database": answers, "migrations": behind, "workers": unknown}
    window = settings.worker_seen_within_seconds
    try:
        with database.session() as session:
            seen = fit_queue.workers_seen_since(session, now() - timedelta(seconds=window))
    except SQLAlchemyError as error:
        failed = Check(False, f"the database did not answer ({type(error).__name__})")
        return {"database": failed, "migrations": Check(True, f"at {head}"), "workers": unknown}
    workers = (
        Check(True, f"{seen} seen in the last {window:g} s")
        if seen
        else Check(False, f"no worker seen in the last {window:g} s (start one: rlqr worker)")
    )
    return {"database": answers, "migrations": Check(True, f"at {head}"), "workers": workers}
