"""Copy a whole database into another, empty one: how an embedded SQLite installation moves to
PostgreSQL when it outgrows one machine. Both are first brought to the newest schema."""

from sqlalchemy import func, insert, select

from app.db import make_engine
from app.migrate import upgrade
from app.models import Base

CHUNK_ROWS = 1000


class TargetNotEmptyError(Exception):
    pass


def copy_database(source_url: str, target_url: str) -> dict[str, int]:
    """Every row of every table, parents before children, in one transaction on the target (a
    failure leaves it empty). Returns the rows copied per table; refuses a target with rows."""
    upgrade(source_url)
    upgrade(target_url)
    source, target = make_engine(source_url), make_engine(target_url)
    counts = {}
    try:
        with source.connect() as reading, target.begin() as writing:
            for table in Base.metadata.sorted_tables:
                if writing.scalar(select(func.count()).select_from(table)):
                    raise TargetNotEmptyError(f"the target's table {table.name} already has rows")
            for table in Base.metadata.sorted_tables:
                counts[table.name] = 0
                for chunk in reading.execute(select(table)).mappings().partitions(CHUNK_ROWS):
                    writing.execute(insert(table), [dict(row) for row in chunk])
                    counts[table.name] += len(chunk)
    finally:
        source.dispose()
        target.dispose()
    return counts
