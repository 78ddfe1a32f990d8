"""API keys: random tokens, shown once, stored as SHA-256 digests, owned by tenants."""

import hashlib
import os
import secrets
from pathlib import Path

from sqlalchemy import bindparam, delete, select
from sqlalchemy.orm import Session

from app.models import ApiKey, DashboardSession, Tenant, now

KEY_PREFIX = "rlqr_"
DEFAULT_TENANT = "default"


def digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def create_key(session: Session, tenant_name: str) -> str:
    """A new key for the tenant (created if new); the only time the key itself is seen."""
    tenant = session.scalar(select(Tenant).where(Tenant.name == tenant_name))
    if tenant is None:
        tenant = Tenant(name=tenant_name)
        session.add(tenant)
        session.flush()
    token = KEY_PREFIX + secrets.token_urlsafe(32)
    session.add(ApiKey(tenant_id=tenant.id, prefix=token[:12], digest=digest(token)))
    session.commit()
    return token


def list_keys(session: Session) -> list[tuple[str, str, str, str | None]]:
    """(tenant, key prefix, created, revoked or None) for every key; never the key itself."""
    rows = session.execute(
        select(Tenant.name, ApiKey.prefix, ApiKey.created_at, ApiKey.revoked_at)
        .join(Tenant, Tenant.id == ApiKey.tenant_id)
        .order_by(Tenant.name, ApiKey.created_at)
    )
    return [
        (name, prefix, created.isoformat(), revoked.isoformat() if revoked else None)
        for name, prefix, created, revoked in rows
    ]


def revoke_key(session: Session, prefix: str) -> int:
    """Revoke the (unrevoked) keys that start with `prefix`; refused unless it names exactly one.
    The dashboard sessions it signed in go with it, in the same transaction."""
    keys = session.scalars(
        select(ApiKey).where(ApiKey.prefix.startswith(prefix), ApiKey.revoked_at.is_(None))
    ).all()
    if len(keys) != 1:
        raise ValueError(f"{len(keys)} active keys start with {prefix!r}; give a prefix that names one")
    keys[0].revoked_at = now()
    session.execute(delete(DashboardSession).where(DashboardSession.api_key_id == keys[0].id))
    session.commit()
    return 1


# Built once: every request runs it, and building the statement costs more than running it.
TENANT_OF_DIGEST = (
    select(Tenant)
    .join(ApiKey, ApiKey.tenant_id == Tenant.id)
    .where(ApiKey.digest == bindparam("digest"), ApiKey.revoked_at.is_(None))
)


def tenant_for_key(session: Session, token: str) -> Tenant | None:
    return session.scalar(TENANT_OF_DIGEST, {"digest": digest(token)})


def active_key(session: Session, token: str) -> ApiKey | None:
    """The key `token` is, unless it is revoked or unknown."""
    return session.scalar(select(ApiKey).where(ApiKey.digest == digest(token), ApiKey.revoked_at.is_(None)))


def tenant_for_key_id(session: Session, key_id: str) -> Tenant | None:
    """The tenant of the key with id `key_id`, unless that key is revoked or deleted."""
    return session.scalar(
        select(Tenant)
        .join(ApiKey, ApiKey.tenant_id == Tenant.id)
        .where(ApiKey.id == key_id, ApiKey.revoked_at.is_(None))
    )


def bootstrap(session: Session, key_file: Path) -> Path | None:
    """On an empty database: tenant `default` and its key, written to `key_file` (mode 0600).
    Returns the file's path when it did so."""
    if session.scalar(select(Tenant.id).limit(1)) is not None:
        return None
    token = create_key(session, DEFAULT_TENANT)
    key_file.parent.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(key_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "w") as handle:
        handle.write(token + "\n")
    return key_file
