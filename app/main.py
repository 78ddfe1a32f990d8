"""The FastAPI application."""

from fastapi import Depends, FastAPI

from app.api import problems
from app.api.deps import checked_parameters
from app.api.limits import BodySizeLimit, RequestRate
from app.api.request_log import RequestLog
from app.api.routes import batches, dashboard, datasets, evaluations, fits
from app.core.config import Settings, get_settings
from app.db import Database


def create_app(settings: Settings | None = None, database: Database | None = None) -> FastAPI:
    settings = settings or get_settings()
    app = FastAPI(
        title="rlqr", version="0.1.0", description="Learn robust linear controllers from demonstrations."
    )
    app.state.settings = settings
    app.state.database = database or Database(
        settings.database_url, settings.database_busy_timeout_seconds, settings.database_pool_size
    )
    app.state.request_rate = RequestRate(settings.rate_limit)
    problems.install(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(RequestLog)  # outermost: every response, a 413 included, is logged
    for api in (datasets, fits, batches, evaluations):
        app.include_router(
            api.router,
            responses=problems.PROBLEM_RESPONSES,
            dependencies=[Depends(checked_parameters)],
        )
    app.include_router(dashboard.router)
    return app
