"""Dependencies shared by the routers: the database session and token checks."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, HTTPException
from sqlalchemy.orm import Session

from service.core.config import Settings, get_settings
from service.core.db import get_session
from service.core.security import verify_token
from service.models import ApiToken

SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def _bearer(authorization: str | None) -> str:
    scheme, _, token = (authorization or "").partition(" ")
    return token.strip() if scheme.lower() == "bearer" else ""


def require_token(session: SessionDep, authorization: Annotated[str | None, Header()] = None) -> ApiToken:
    token = verify_token(session, _bearer(authorization))
    if token is None:
        raise HTTPException(401, "a valid API token is required: 'Authorization: Bearer <token>' "
                                 "(create one with 'lobench token create')")
    return token


def read_access(session: SessionDep, settings: SettingsDep,
                authorization: Annotated[str | None, Header()] = None) -> None:
    if settings.read_token_required:
        require_token(session, authorization)


def get_or_404(session: Session, model, key: int, what: str):
    """The row of ``model`` with primary key ``key``, or a 404 saying ``no <what> <key>``."""
    row = session.get(model, key)
    if row is None:
        raise HTTPException(404, f"no {what} {key}")
    return row


WriteToken = Annotated[ApiToken, Depends(require_token)]
ReadAccess = Depends(read_access)
