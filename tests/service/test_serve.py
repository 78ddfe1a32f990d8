"""The app as `rlqr serve` builds it in each API process."""

import gc
import logging

from app.main import served_app


def test_the_served_app_leaves_its_start_up_objects_out_of_garbage_collection():
    handlers = logging.getLogger().handlers[:]
    gc.unfreeze()
    try:
        served_app()
        frozen = gc.get_freeze_count()
    finally:
        gc.unfreeze()
        logging.getLogger().handlers[:] = handlers
    assert frozen > 100_000  # torch, SQLAlchemy, FastAPI and the app: a 150 ms full collection
