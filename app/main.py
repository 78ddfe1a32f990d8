"""The FastAPI application: as tests build it (`create_app`), as `rlqr serve` runs it in each
process (`served_app`), and its OpenAPI document (`openapi_yaml`)."""

import gc
import os
import signal
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from types import FrameType
from typing import Any

from fastapi import Depends, FastAPI
from starlette.routing import Route

from app import dashboard
from app.api import openapi, problems
from app.api.deps import checked_parameters, no_nul_characters
from app.api.limits import BodySizeLimit, PlainBodies, RequestRate
from app.api.request_log import RequestLog
from app.api.routes import analysis, batches, datasets, evaluations, fits, health
from app.core.config import Settings, get_settings
from app.core.json_logs import configure as configure_logging
from app.core.processes import SERVE_PID_VARIABLE, exit_when_orphaned
from app.db import Database
from app.services.evaluations import EvaluationPool
from app.services.events import OpenStreams
from app.services.health import RecentReadiness


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    yield
    await app.state.evaluations.close()


def create_app(settings: Settings | None = None, database: Database | None = None) -> FastAPI:
    settings = settings or get_settings()
    app = FastAPI(
        title="rlqr",
        version="0.1.0",
        description="Learn robust linear controllers from demonstrations.",
        lifespan=lifespan,
        generate_unique_id_function=openapi.operation_id,
        docs_url=None,  # served by openapi.install, with their assets (no CDN)
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.evaluations = EvaluationPool(settings)
    app.state.database = database or Database.from_settings(settings)
    app.state.request_rate = RequestRate(settings.rate_limit)
    app.state.readiness = RecentReadiness(settings.readiness_cache_seconds)
    app.state.streams = OpenStreams(settings.max_streams_per_tenant)
    app.state.closing = threading.Event()  # set as the server starts to shut down: streams end
    problems.install(app)
    openapi.install(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(PlainBodies)
    app.add_middleware(RequestLog)  # outermost: every response, a 413 included, is logged
    apis = (datasets, fits, analysis, batches, evaluations, health)
    for api in apis:
        app.include_router(api.router, dependencies=[Depends(checked_parameters)])
    for area in dashboard.AREAS:
        app.include_router(area.router, dependencies=[Depends(no_nul_characters)])
    # What a 405's Allow header is read from: every endpoint, the included routers' among them.
    app.state.endpoints = [route for route in app.routes if isinstance(route, Route)] + [
        route for module in (*apis, *dashboard.AREAS) for route in module.router.routes
    ]
    return app


def served_app() -> FastAPI:
    """The app as `rlqr serve` runs it in each of its processes (settings from the environment)."""
    configure_logging()
    serve_pid = os.environ.get(SERVE_PID_VARIABLE)
    if serve_pid is not None and int(serve_pid) == os.getppid():  # one of uvicorn's processes
        exit_when_orphaned(int(serve_pid))
    app = create_app()
    _close_streams_on_shutdown(app)
    # What start-up built (some 300,000 objects: torch, SQLAlchemy, FastAPI, the app) lives as
    # long as the process. Frozen, the garbage collector no longer walks it: a full collection
    # took 150 ms here, a pause that every request in flight waited through (the p99 under load).
    gc.collect()
    gc.freeze()
    return app


def _close_streams_on_shutdown(app: FastAPI) -> None:
    """At SIGTERM or SIGINT, before uvicorn's own handling (whose handlers are in place while the
    app is loaded), the event streams are told to end: uvicorn's graceful shutdown waits for
    every open request, and a stream never ends by itself. They held shutdown for its whole
    30 s and were then cut, with no event and three tracebacks each in the log."""
    for signum in (signal.SIGTERM, signal.SIGINT):
        uvicorns = signal.getsignal(signum)

        def closing(received: int, frame: FrameType | None, uvicorns: Any = uvicorns) -> None:
            app.state.closing.set()
            if callable(uvicorns):
                uvicorns(received, frame)

        signal.signal(signum, closing)


def openapi_yaml() -> str:
    """The API's OpenAPI document as YAML (what openapi.yaml at the repository root holds)."""
    import yaml

    class Dumper(yaml.SafeDumper):
        """Text of several lines (descriptions) as a block, as written (where YAML allows it)."""

    def text(dumper: yaml.SafeDumper, value: str) -> yaml.ScalarNode:
        return dumper.represent_scalar("tag:yaml.org,2002:str", value, style="|" if "\n" in value else None)

    Dumper.add_representer(str, text)
    app = create_app(Settings(database_url="sqlite://"))
    return yaml.dump(app.openapi(), Dumper=Dumper, sort_keys=False, allow_unicode=True)
