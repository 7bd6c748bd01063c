"""Dependencies shared by the routers: the database session and token checks."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Path, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from service.core.config import Settings, get_settings
from service.core.db import get_session
from service.core.security import verify_token
from service.models import ApiToken

SessionDep = Annotated[Session, Depends(get_session)]
#: a primary key in a path: the columns are 32-bit, and PostgreSQL refuses to compare them with a larger
#: number, so a larger one is a 422 here rather than a database error
INT32_MAX = 2**31 - 1
RowId = Annotated[int, Path(ge=1, le=INT32_MAX)]
PageLimit = Annotated[int, Query(ge=1, le=500)]
#: past the last row is an empty page; past 64 bits PostgreSQL would refuse the OFFSET itself
PageOffset = Annotated[int, Query(ge=0, le=INT32_MAX)]
SettingsDep = Annotated[Settings, Depends(get_settings)]

#: declared in the OpenAPI document on the write operations (the "Authorize" button of /docs);
#: a missing or malformed header gets this service's 401 below, not FastAPI's 403
bearer_scheme = HTTPBearer(scheme_name="token", auto_error=False,
                           description="an API token from 'lobench token create'")
MISSING_TOKEN = ("a valid API token is required: 'Authorization: Bearer <token>' "
                 "(create one with 'lobench token create')")


def bearer_token(authorization: str | None) -> str:
    scheme, _, token = (authorization or "").partition(" ")
    return token.strip() if scheme.lower() == "bearer" else ""


#: the dashboard keeps a token given once as ``?token=`` in this cookie
TOKEN_COOKIE = "lobench_token"


def holds_token(request: Request, session: Session) -> bool:
    """Whether the request carries a valid token (header or the dashboard's cookie): an operator, who
    may see what users do not (a failed run's traceback, the worker's host and process)."""
    token = bearer_token(request.headers.get("authorization")) or request.cookies.get(TOKEN_COOKIE, "")
    return bool(token) and verify_token(session, token) is not None


def _valid_token(session: Session, token: str) -> ApiToken:
    row = verify_token(session, token)
    if row is None:
        raise HTTPException(401, MISSING_TOKEN, headers={"WWW-Authenticate": "Bearer"})
    return row


def require_token(session: SessionDep,
                  credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)]) -> ApiToken:
    return _valid_token(session, credentials.credentials if credentials else "")


def read_access(request: Request, session: SessionDep, settings: SettingsDep) -> None:
    # not declared as security in the OpenAPI document: reads are open unless the setting says otherwise
    if settings.read_token_required:
        _valid_token(session, bearer_token(request.headers.get("authorization")))


def metric_parameter(metric: str) -> str:
    """A ``metric`` query parameter in its canonical spelling; a 422 naming the parameter otherwise."""
    from lo_core.metrics import metric_name, parse_metric
    from service.ablation import SpecError

    try:
        return metric_name(*parse_metric(metric))
    except ValueError as e:
        raise SpecError("metric", str(e)) from None


def get_or_404(session: Session, model, key: int, what: str):
    """The row of ``model`` with primary key ``key``, or a 404 saying ``no <what> <key>``."""
    row = session.get(model, key)
    if row is None:
        raise HTTPException(404, f"no {what} {key}")
    return row


WriteToken = Annotated[ApiToken, Depends(require_token)]
ReadAccess = Depends(read_access)
