"""The Alembic migrations build exactly the schema the models describe, on either database."""

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext

from app.db import Database
from app.migrate import upgrade
from app.models import Base
from tests.service.conftest import BOTH_DATABASES


@BOTH_DATABASES
def test_migrations_match_the_models(database_url):
    upgrade(database_url)  # the fixture's database is migrated already: a second run is a no-op
    database = Database(database_url)
    try:
        with database.engine.connect() as connection:
            differences = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    finally:
        database.engine.dispose()
    assert differences == []
