"""Idempotency-Key: a POST retried with the same key and body gets the first response again;
the same key with a different body is refused (422). The record is written in the same
transaction as what the request created, so a response is never replayed for work that was
rolled back."""

import hashlib
import json
from collections.abc import Callable

from fastapi.encoders import jsonable_encoder
from fastapi.responses import JSONResponse
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.api.problems import Problem
from app.models import IdempotencyRecord, Tenant

HEADER = "Idempotency-Key"
MAX_KEY_LENGTH = 200


def request_digest(method: str, path: str, body: object) -> str:
    canonical = json.dumps(jsonable_encoder(body), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(f"{method} {path} {canonical}".encode()).hexdigest()


def once(
    key: str | None, digest: str, create: Callable[[Session, Tenant], tuple[int, object, dict[str, str]]]
) -> Callable[[Session, Tenant], JSONResponse]:
    """The work (for `Caller.run`) of a POST under `key`: `create(session, tenant)` does the
    request's work without committing and returns (status, body, headers); a retry replays it."""

    def work(session: Session, tenant: Tenant) -> JSONResponse:
        if key is not None and not 1 <= len(key) <= MAX_KEY_LENGTH:
            raise Problem(
                422, "Invalid request", f"{HEADER} must have 1 to {MAX_KEY_LENGTH} characters", HEADER
            )
        if key is not None and (earlier := session.get(IdempotencyRecord, (tenant.id, key))) is not None:
            return _replay(earlier, digest)
        status, body, headers = create(session, tenant)
        content = jsonable_encoder(body)
        if key is not None:
            session.add(
                IdempotencyRecord(
                    tenant_id=tenant.id,
                    key=key,
                    request_digest=digest,
                    status_code=status,
                    body=content,
                    headers=headers,
                )
            )
        try:
            session.commit()
        except IntegrityError:  # the same key raced in from another request: answer as it did
            session.rollback()
            earlier = session.get(IdempotencyRecord, (tenant.id, key))
            if earlier is None:
                raise
            return _replay(earlier, digest)
        return JSONResponse(content, status_code=status, headers=headers)

    return work


def _replay(record: IdempotencyRecord, digest: str) -> JSONResponse:
    if record.request_digest != digest:
        raise Problem(422, "Invalid request", f"this {HEADER} was used with a different request", HEADER)
    return JSONResponse(record.body, status_code=record.status_code, headers=record.headers)
