"""Idle workers woken as fits are queued, instead of at their next look at the queue (every half
second): `announce` in the transaction that queues fits, `Waiter.wait` in a worker with nothing
to do. An announcement is only a hint to look now; a worker that misses one (it was busy, its
listening connection broke) finds the fits at its next look, as without it.

PostgreSQL: NOTIFY on a channel, which the server delivers when the transaction commits (never
for one rolled back), to every worker LISTENing on a connection of its own, wherever it runs.
SQLite: the API and the workers share the database's file system, so the commit touches a file
beside the database (`<database>.queued`), whose change a waiting worker looks for every 20 ms
(a stat: no database work, no lock).
"""

import logging
import os
import threading
import time
from pathlib import Path

import psycopg
from sqlalchemy import event, make_url, text
from sqlalchemy.orm import Session

log = logging.getLogger("rlqr.queue")

CHANNEL = "rlqr_fits_queued"
_ANNOUNCING = "rlqr_announcing"  # in Session.info: an announcement is due at this commit
_SQLITE_LOOK_SECONDS = 0.02


def signal_file(url: str) -> Path | None:
    """The file a SQLite database's announcements touch; None for other databases and for a
    database in memory (one process: nothing to wake)."""
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite" or parsed.database in (None, "", ":memory:"):
        return None
    return Path(f"{parsed.database}.queued")


def announce(session: Session) -> None:
    """Tell idle workers, once this session's transaction commits, that fits were queued."""
    if session.info.get(_ANNOUNCING):
        return
    bind = session.get_bind()
    if bind.dialect.name == "postgresql":
        session.execute(text(f"NOTIFY {CHANNEL}"))  # sent at commit; several in one are one
        committed = _announced
    else:
        path = signal_file(bind.engine.url.render_as_string(hide_password=False))
        if path is None:
            return

        def committed(session: Session) -> None:
            _announced(session)
            _touch(path)

    session.info[_ANNOUNCING] = True
    event.listen(session, "after_commit", committed, once=True)
    event.listen(session, "after_rollback", _announced, once=True)


_UNTOUCHABLE: set[Path] = set()  # wake-up files said to be untouchable (once per process each)


def _touch(path: Path) -> None:
    """The wake-up file's time set to now (made if need be), never through a symbolic link (a
    dangling one had its target created); where that cannot be, said once: it is a hint, the
    workers' next look (every half second) finds the fits anyway."""
    try:
        descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
        try:
            os.utime(descriptor)
        finally:
            os.close(descriptor)
    except OSError as error:
        if path not in _UNTOUCHABLE:
            _UNTOUCHABLE.add(path)
            why = "a symbolic link, not followed" if path.is_symlink() else error.strerror or str(error)
            log.warning(
                "cannot touch %s (%s): idle workers find queued fits at their next look, every half second",
                path,
                why,
            )


def _announced(session: Session) -> None:
    session.info.pop(_ANNOUNCING, None)


class Waiter:
    """A worker's wait for an announcement (`wait`), on the database at `url`."""

    def __init__(self, url: str) -> None:
        parsed = make_url(url)
        self.postgres = parsed.get_backend_name() == "postgresql"
        self.conninfo = parsed.set(drivername="postgresql").render_as_string(hide_password=False)
        self.path = signal_file(url)
        self.connection: psycopg.Connection | None = None
        self.seen = self._touched()

    def wait(self, seconds: float, stopping: threading.Event) -> None:
        """Until fits may have been queued since the last wait, `stopping` is set, or `seconds`
        have passed."""
        if self.postgres:
            self._wait_for_notification(seconds, stopping)
            return
        deadline = time.monotonic() + seconds
        while not stopping.is_set():
            touched = self._touched()
            if touched != self.seen:
                self.seen = touched
                return
            left = deadline - time.monotonic()
            if left <= 0 or stopping.wait(min(_SQLITE_LOOK_SECONDS, left)):
                return

    def close(self) -> None:
        if self.connection is not None:
            self.connection.close()
            self.connection = None

    def _touched(self) -> int | None:
        if self.path is None:
            return None
        try:
            return os.stat(self.path).st_mtime_ns
        except OSError:
            return None

    def _wait_for_notification(self, seconds: float, stopping: threading.Event) -> None:
        try:
            if self.connection is None:
                self.connection = psycopg.connect(self.conninfo, autocommit=True, connect_timeout=5)
                self.connection.execute(f"LISTEN {CHANNEL}")
            for _ in self.connection.notifies(timeout=seconds, stop_after=1):
                pass
            # Announcements that came together wake once: the look that follows sees them all.
            for _ in self.connection.notifies(timeout=0):
                pass
        except psycopg.Error as error:
            log.warning("not listening for queued fits (%s); looking every %.1f s", error, seconds)
            self.close()
            stopping.wait(seconds)
