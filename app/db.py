"""The database: engine and sessions. SQLite (a file, WAL) by default; any SQLAlchemy URL works."""

import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import create_engine, event, text
from sqlalchemy.engine import Engine
from sqlalchemy.engine.interfaces import DBAPIConnection
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import ConnectionPoolEntry

from app.core.config import Settings


def make_engine(
    url: str,
    busy_timeout_seconds: float = 5.0,
    pool_size: int = 5,
    statement_timeout_seconds: float | None = None,
) -> Engine:
    """`busy_timeout_seconds`: how long a statement waits for SQLite's write lock before the
    database counts as busy (the API answers 503, a worker backs off). `pool_size`: connections
    kept open for reuse. `statement_timeout_seconds`: on PostgreSQL, how long a statement may run
    before the server cancels it (a query a request made costly stops there, whether or not its
    client is still waiting)."""
    if url.startswith("sqlite"):
        engine = create_engine(
            url,
            pool_size=pool_size,
            connect_args={"check_same_thread": False, "timeout": busy_timeout_seconds},
        )

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(connection: DBAPIConnection, _record: ConnectionPoolEntry) -> None:
            cursor = connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_seconds * 1000)}")
            cursor.close()

        return engine
    connect_args = {}
    if statement_timeout_seconds is not None and url.startswith("postgresql"):
        connect_args["options"] = f"-c statement_timeout={round(statement_timeout_seconds * 1000)}"
    return create_engine(url, pool_size=pool_size, pool_pre_ping=True, connect_args=connect_args)


class DatabaseBusyError(Exception):
    """SQLite's write lock was not had within the busy timeout."""


class Database:
    """An engine and its session factory."""

    def __init__(
        self,
        url: str,
        busy_timeout_seconds: float = 5.0,
        pool_size: int = 5,
        statement_timeout_seconds: float | None = None,
    ) -> None:
        self.url = url
        self.engine = make_engine(url, busy_timeout_seconds, pool_size, statement_timeout_seconds)
        self.sessions = sessionmaker(self.engine, expire_on_commit=False)
        self.busy_timeout_seconds = busy_timeout_seconds
        # SQLite has one writer at a time. This process's threads take turns here, where a waiting
        # thread wakes as soon as the turn is free; in SQLite's busy handler, which polls with
        # sleeps growing to 100 ms, 30 threads at once left some waiting past the busy timeout.
        self._writer_turn = threading.Lock() if url.startswith("sqlite") else None

    @classmethod
    def from_settings(cls, settings: Settings) -> "Database":
        return cls(
            settings.database_url,
            settings.database_busy_timeout_seconds,
            settings.database_pool_size,
            settings.database_statement_timeout_seconds,
        )

    @contextmanager
    def session(self) -> Iterator[Session]:
        with self.sessions() as session:
            yield session

    @contextmanager
    def write_session(self) -> Iterator[Session]:
        """A session whose transaction is a write transaction from the start (`write_transaction`);
        on SQLite, one of this process's at a time."""
        with self._turn_to_write(), self.session() as session:
            write_transaction(session)
            yield session

    @contextmanager
    def _turn_to_write(self) -> Iterator[None]:
        if self._writer_turn is None:
            yield
            return
        if not self._writer_turn.acquire(timeout=self.busy_timeout_seconds):
            raise DatabaseBusyError(f"no turn to write within {self.busy_timeout_seconds} s")
        try:
            yield
        finally:
            self._writer_turn.release()


class StatementsStoppedError(Exception):
    """The session's statements were stopped (`Interruptible.interrupt`) before this one."""


class Interruptible:
    """The statements of one session that another thread may stop (`interrupt`), between
    `held(session)` and the end of that block: the one running, by SQLite's interrupt or
    PostgreSQL's cancel request, and every one after it, which raises StatementsStoppedError
    instead of running (a listing runs several; one whose client left while it waited for the
    thread pool or a connection never starts). Never after the block, when the connection may
    be back in the pool and another session's."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._connection: Any = None
        self.interrupted = False

    @contextmanager
    def held(self, session: Session) -> Iterator[None]:
        if self.interrupted:
            raise StatementsStoppedError("stopped before the first statement")
        bound = session.connection()
        with self._lock:
            self._connection = bound.connection.dbapi_connection
        event.listen(bound, "before_cursor_execute", self._refuse_if_interrupted)
        try:
            yield
        finally:
            event.remove(bound, "before_cursor_execute", self._refuse_if_interrupted)
            with self._lock:
                self._connection = None

    def _refuse_if_interrupted(self, *_: Any) -> None:
        if self.interrupted:
            raise StatementsStoppedError("stopped before this statement")

    def interrupt(self) -> None:
        """Stop the statement running now (the block's work then raises) and those after it."""
        with self._lock:
            self.interrupted = True
            if self._connection is None:
                return
            if isinstance(self._connection, sqlite3.Connection):
                self._connection.interrupt()
            else:
                self._connection.cancel_safe(timeout=5)


def write_transaction(session: Session) -> None:
    """Start the session's transaction as a write transaction. On SQLite it takes the write lock
    at once (BEGIN IMMEDIATE, waiting up to the busy timeout): a transaction that read first and
    wrote later could not take the lock if another writer committed in between (SQLite answers
    "database is locked" at once, without waiting), and its reads would not see what it writes
    over. PostgreSQL needs nothing here (its writers lock rows: FOR UPDATE)."""
    if session.get_bind().dialect.name == "sqlite":
        session.execute(text("BEGIN IMMEDIATE"))
