"""API keys at rest: create, list, revoke, and find the key a token belongs to.

A token is ``tgng_<prefix>_<secret>``: the prefix (8 random characters) is public and finds the
row; the secret (32 random bytes) never is. A row keeps the salted SHA-256 of the whole token.
"""

import hashlib
import hmac
import re
import secrets
from dataclasses import dataclass

from sqlalchemy import Engine, select, update
from sqlalchemy.orm import Session

from service.storage.models import ApiKey, utcnow

TOKEN_PATTERN = re.compile(r"tgng_([A-Za-z0-9]{8})_([A-Za-z0-9_-]{43})")
_ALPHABET = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789"


@dataclass(frozen=True)
class KeyInfo:
    """What a verified token grants: the key's id, name and scope."""

    id: int
    name: str
    scope: str


def token_hash(salt: str, token: str) -> str:
    """Hex SHA-256 of the salt and the token."""
    return hashlib.sha256(bytes.fromhex(salt) + token.encode()).hexdigest()


def parse_prefix(token: str) -> str | None:
    """The prefix of a well-formed token, else None (then no key can match it)."""
    match = TOKEN_PATTERN.fullmatch(token)
    return None if match is None else match.group(1)


def create_key(session: Session, name: str, scope: str) -> tuple[ApiKey, str]:
    """A new key row (flushed, not committed) and its token, which is shown only this once."""
    while True:
        prefix = "".join(secrets.choice(_ALPHABET) for _ in range(8))
        if session.execute(select(ApiKey.id).where(ApiKey.prefix == prefix)).first() is None:
            break
    token = f"tgng_{prefix}_{secrets.token_urlsafe(32)}"
    salt = secrets.token_hex(16)
    row = ApiKey(
        name=name, prefix=prefix, salt=salt, token_hash=token_hash(salt, token), scope=scope
    )
    session.add(row)
    session.flush()
    return row, token


def list_keys(session: Session) -> list[ApiKey]:
    """Every key, revoked ones included, oldest first."""
    return list(session.execute(select(ApiKey).order_by(ApiKey.id)).scalars())


def revoke_key(session: Session, ref: str) -> ApiKey | None:
    """Revoke the key whose id or prefix is ``ref`` (not committed); None if there is none.
    Revoking a revoked key keeps its first revocation time."""
    cond = ApiKey.id == int(ref) if ref.isdigit() else ApiKey.prefix == ref
    row = session.execute(select(ApiKey).where(cond)).scalar_one_or_none()
    if row is None:
        return None
    if row.revoked_at is None:
        session.execute(update(ApiKey).where(ApiKey.id == row.id).values(revoked_at=utcnow()))
        session.refresh(row)
    return row


def any_key(engine: Engine) -> bool:
    """Whether any key row exists, revoked or not."""
    with engine.connect() as conn:
        return conn.execute(select(ApiKey.id).limit(1)).first() is not None


def verify(engine: Engine, token: str) -> KeyInfo | None:
    """The unrevoked key of ``token``, or None. One indexed lookup by the prefix."""
    prefix = parse_prefix(token)
    if prefix is None:
        return None
    with engine.connect() as conn:
        row = conn.execute(
            select(
                ApiKey.id, ApiKey.name, ApiKey.scope, ApiKey.salt, ApiKey.token_hash,
                ApiKey.revoked_at,
            ).where(ApiKey.prefix == prefix)
        ).first()
    if row is None or row.revoked_at is not None:
        return None
    if not hmac.compare_digest(token_hash(row.salt, token), row.token_hash):
        return None
    return KeyInfo(row.id, row.name, row.scope)

