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

from app import fit_queue
from app.core.config import Settings
from app.core.security import digest
from app.main import create_app
from app.models import ApiKey, Tenant
from tests.service.conftest import BOTH_DATABASES

pytestmark = BOTH_DATABASES  # what each database refuses differs (NUL characters, JSON numbers)
EXAMPLES = int(os.environ.get("RLQR_FUZZ_EXAMPLES", "10"))
# The rate limit is lifted so that every generated request reaches the operation under test.
APP = create_app(Settings(database_url="sqlite://", rate_limit="1000000/second"))
schema = schemathesis.openapi.from_path(Path(__file__).parents[2] / "openapi.yaml")
schema.app = APP  # the operations take the app when they are collected


# One key for every test's fresh database: schemathesis applies auth when it makes a case, which
# may be before the test's fixtures run.
FUZZ_KEY = "rlqr_fuzzing-key-of-the-tenant-alice"


@schema.auth(refresh_interval=None)
class TenantKey:
    """The tenant's Bearer key, applied by schemathesis itself, so that its cases without
    authentication stay without it."""

    def get(self, case, context) -> str:
        return FUZZ_KEY

    def set(self, case, data: str, context) -> None:
        case.headers["Authorization"] = f"Bearer {data}"


@pytest.fixture
def app_under_test(settings, database):
    """Each operation's cases run against a fresh database, with FUZZ_KEY a key of tenant alice."""
    with database.session() as session:
        tenant = Tenant(name="alice")
        session.add(tenant)
        session.flush()
        session.add(ApiKey(tenant_id=tenant.id, prefix=FUZZ_KEY[:12], digest=digest(FUZZ_KEY)))
        session.commit()
        # A worker seen: /readyz is a 200, not a 503.
        fit_queue.heartbeat(session, "fuzz-worker", lease_seconds=30)
    APP.state.settings, APP.state.database = settings, database


@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_error_and_every_response_as_documented(case, app_under_test):
    # positive_data_acceptance expects every schema-valid body to be accepted, but agreement between
    # fields (a K of m x n for the A given, rows of one width, D of n + m) is not expressible in
    # JSON Schema, so a 422 naming the field is the right answer to many schema-valid bodies.
    case.call_and_validate(
        base_url="http://testserver",
        excluded_checks=[schemathesis.checks.positive_data_acceptance],
    )
