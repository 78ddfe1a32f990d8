"""The FastAPI application."""

from fastapi import FastAPI

from app.api import problems
from app.api.limits import BodySizeLimit
from app.api.routes import batches, dashboard, datasets, evaluations, fits
from app.core.config import Settings, get_settings
from app.db import Database


def create_app(settings: Settings | None = None, database: Database | None = None) -> FastAPI:
    settings = settings or get_settings()
    app = FastAPI(
        title="rlqr", version="0.1.0", description="Learn robust linear controllers from demonstrations."
    )
    app.state.settings = settings
    app.state.database = database or Database(settings.database_url)
    problems.install(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    app.include_router(datasets.router)
    app.include_router(fits.router)
    app.include_router(batches.router)
    app.include_router(evaluations.router)
    app.include_router(dashboard.router)
    return app
