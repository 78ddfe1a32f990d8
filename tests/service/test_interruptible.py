"""A GET's statements stopped when its client leaves (`app.db.Interruptible`), on SQLite and on
PostgreSQL: the one running, every one after it, and all of them where the client left before
the first began (it waited for the thread pool or a connection). Over real HTTP:
test_request_bounds."""

import pytest
from sqlalchemy import text

from app.db import Interruptible, StatementsStoppedError
from tests.service.conftest import BOTH_DATABASES

pytestmark = BOTH_DATABASES


def test_a_client_gone_before_the_first_statement_runs_none(database):
    statements = Interruptible()
    statements.interrupt()
    with database.session() as session, pytest.raises(StatementsStoppedError):
        with statements.held(session):
            pytest.fail("the block's work ran")


def test_the_statements_after_an_interrupt_do_not_run(database):
    statements = Interruptible()
    with database.session() as session:
        with statements.held(session):
            assert session.execute(text("SELECT 1")).scalar() == 1
            statements.interrupt()
            with pytest.raises(StatementsStoppedError):
                session.execute(text("SELECT 2"))
        session.rollback()
    with database.session() as session:  # the connection, back in the pool, serves the next session
        assert session.execute(text("SELECT 3")).scalar() == 3
