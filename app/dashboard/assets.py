"""The dashboard's script and style sheet, served by the app (the Content-Security-Policy
allows no other source, and no inline script or style)."""

from pathlib import Path

from fastapi import APIRouter, Response
from fastapi.concurrency import run_in_threadpool

from app.api.problems import Problem
from app.dashboard.pages import UNCACHED_HEADERS

router = APIRouter(include_in_schema=False)
STATIC = Path(__file__).parent / "static"
STATIC_TYPES = {".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8"}


@router.get("/static/{name}")
async def static(name: str) -> Response:
    """Only the files of app/dashboard/static/, by name."""
    content = await run_in_threadpool(_read, name)  # file I/O: off the event loop
    if content is None:
        raise Problem(404, "Not found", f"no static file {name}")
    return Response(content, media_type=STATIC_TYPES[Path(name).suffix], headers=UNCACHED_HEADERS)


def _read(name: str) -> bytes | None:
    path = STATIC / name
    if path.suffix not in STATIC_TYPES or path.name != name or not path.is_file():
        return None
    return path.read_bytes()
