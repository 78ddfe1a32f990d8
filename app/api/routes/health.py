"""Liveness and readiness, for a deployment's probes and the compose file: no key needed."""

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from app.api.problems import PROBLEM_JSON, ProblemDetail
from app.schemas import Alive, CheckOut, Ready
from app.services import health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Alive)
async def alive() -> Alive:
    """200 while the process answers (it reads nothing)."""
    return Alive(status="ok")


@router.get("/readyz", response_model=Ready)
async def ready(request: Request) -> JSONResponse:
    """200 when the database answers, its schema is at this code's newest migration and a
    worker's heartbeat is recent (RLQR_WORKER_SEEN_WITHIN_SECONDS); else 503, a problem whose
    `checks` (as in the 200) say which failed."""
    checks = await run_in_threadpool(health.readiness, request.app.state.database, request.app.state.settings)
    out = {name: CheckOut(ok=check.ok, detail=check.detail) for name, check in checks.items()}
    if all(check.ok for check in checks.values()):
        return JSONResponse(Ready(status="ready", checks=out).model_dump())
    failed = "; ".join(f"{name}: {check.detail}" for name, check in checks.items() if not check.ok)
    problem = ProblemDetail(
        type="about:blank",
        title="Service unavailable",
        status=503,
        detail=f"not ready ({failed})",
        instance=request.url.path,
    )
    body = problem.model_dump(exclude_none=True) | {
        "checks": {name: c.model_dump() for name, c in out.items()}
    }
    return JSONResponse(body, status_code=503, media_type=PROBLEM_JSON, headers={"Retry-After": "5"})
