"""Property-based fuzzing of the whole API from the committed openapi.yaml (schemathesis, in
process against the ASGI app, authenticated as a tenant): no 5xx, every response as documented.

The suite runs a bounded number of cases per operation; the longer run is
    RLQR_FUZZ_EXAMPLES=200 .venv/bin/pytest tests/service/test_fuzz.py
"""

import os
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings

from app.core.config import Settings
from app.main import create_app

EXAMPLES = int(os.environ.get("RLQR_FUZZ_EXAMPLES", "10"))
# The rate limit is lifted so that every generated request reaches the operation under test.
APP = create_app(Settings(database_url="sqlite://", rate_limit="1000000/second"))
schema = schemathesis.openapi.from_path(Path(__file__).parents[2] / "openapi.yaml")
schema.app = APP  # the operations take the app when they are collected


@pytest.fixture
def app_under_test(settings, database):
    """Each operation's cases run against a fresh database."""
    APP.state.settings, APP.state.database = settings, database


@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_error_and_every_response_as_documented(case, app_under_test, alice):
    # positive_data_acceptance expects every schema-valid body to be accepted, but agreement between
    # fields (a K of m x n for the A given, rows of one width, D of n + m) is not expressible in
    # JSON Schema, so a 422 naming the field is the right answer to many schema-valid bodies.
    case.call_and_validate(
        base_url="http://testserver",
        headers=alice,
        excluded_checks=[schemathesis.checks.positive_data_acceptance],
    )
