"""API tokens: random, shown once, stored as a SHA-256 hash, revocable."""

from __future__ import annotations

import hashlib
import logging
import re
import secrets

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service.models import ApiToken, utcnow

TOKEN_PREFIX = "lob_"
#: a token wherever it appears (token_urlsafe's alphabet), and any ``token=`` query parameter
_SECRETS = re.compile(rf"{TOKEN_PREFIX}[A-Za-z0-9_-]+|(?<=token=)[^&\s\"]+")


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def create_token(session: Session, name: str) -> tuple[ApiToken, str]:
    """A new token; the plain value is returned here and never again."""
    token = TOKEN_PREFIX + secrets.token_urlsafe(32)
    row = ApiToken(name=name, token_hash=hash_token(token), prefix=token[:10])
    session.add(row)
    session.commit()
    return row, token


def verify_token(session: Session, token: str) -> ApiToken | None:
    if not token:
        return None
    row = session.scalar(select(ApiToken).where(ApiToken.token_hash == hash_token(token)))
    if row is None or row.revoked_at is not None:
        return None
    return row


def revoke_token(session: Session, token_id: int) -> bool:
    changed = session.execute(
        update(ApiToken).where(ApiToken.id == token_id, ApiToken.revoked_at.is_(None)).values(revoked_at=utcnow())
    ).rowcount
    session.commit()
    return bool(changed)


class RedactTokens(logging.Filter):
    """Masks tokens in log records. The dashboard takes ``?token=...`` once (then a cookie), and the
    access log writes every address it is asked for."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(_SECRETS.sub("[redacted]", a) if isinstance(a, str) else a for a in record.args)
        if isinstance(record.msg, str):
            record.msg = _SECRETS.sub("[redacted]", record.msg)
        return True


REDACT_TOKENS = RedactTokens()
