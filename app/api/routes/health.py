"""Liveness and readiness, for a deployment's probes and the compose file: no key needed. What
readiness found (the migration at head, the workers seen, a database's error) is told only to a
caller with a valid key; a probe without one is told ready or not."""

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from app.api.deps import CHALLENGE
from app.api.problems import PROBLEM_JSON, Problem, ProblemDetail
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
    worker's heartbeat is recent (RLQR_WORKER_SEEN_WITHIN_SECONDS); else 503. Checked at most
    once a second per API process (RLQR_READINESS_CACHE_SECONDS). With a valid key, the answer
    (the 503's problem too) has the `checks` and what each found; without one, only whether
    the service is ready (an invalid key: 401; a key the database is not there to check: as
    without one)."""
    state = request.app.state
    told = False
    # Read here, not as the API's security dependency: the document would then say a key is
    # required, and a probe needs none.
    scheme, _, key = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and key:
        valid = await run_in_threadpool(health.key_is_valid, state.database, key.strip())
        if valid is False:
            raise Problem(401, "Unauthorized", "the key is not valid", headers=CHALLENGE)
        told = bool(valid)  # None: the database cannot say whose key it is, nor hear more
    checks = await run_in_threadpool(state.readiness, state.database, state.settings)
    out = (
        {name: CheckOut(ok=check.ok, detail=check.detail) for name, check in checks.items()} if told else None
    )
    if all(check.ok for check in checks.values()):
        return JSONResponse(Ready(status="ready", checks=out).model_dump(exclude_none=True))
    failed = "; ".join(f"{name}: {check.detail}" for name, check in checks.items() if not check.ok)
    problem = ProblemDetail(
        type="about:blank",
        title="Service unavailable",
        status=503,
        detail=f"not ready ({failed})" if told else "not ready",
        instance=request.url.path,
    )
    body = problem.model_dump(exclude_none=True)
    if out is not None:
        body["checks"] = {name: c.model_dump() for name, c in out.items()}
    return JSONResponse(body, status_code=503, media_type=PROBLEM_JSON, headers={"Retry-After": "5"})
