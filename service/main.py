"""The FastAPI application: ``uvicorn service.main:app`` (or ``lobench serve``)."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from lo_core import __version__
from service.ablation import SpecError
from service.api.main import api_router
from service.core.config import get_settings
from service.web.routes import router as dashboard_router

API_PREFIX = "/api/v1"


def _error(status: int, message: str, field: str | None = None) -> JSONResponse:
    return JSONResponse({"message": message, "field": field}, status_code=status)


class BodySizeLimit:
    """Refuses a request body above the limit before any of it is parsed (413)."""

    def __init__(self, app, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            return await _error(413, f"request body larger than {self.max_bytes} bytes")(scope, receive, send)
        seen = 0

        async def limited_receive():
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.max_bytes:
                raise _TooLarge()
            return message

        try:
            return await self.app(scope, limited_receive, send)
        except _TooLarge:
            return await _error(413, f"request body larger than {self.max_bytes} bytes")(scope, receive, send)


class _TooLarge(Exception):
    pass


def create_app() -> FastAPI:
    settings = get_settings()
    app = FastAPI(title="lo-bench", version=__version__, openapi_url=f"{API_PREFIX}/openapi.json",
                  docs_url="/docs", description="Ablation benchmarks for LiDAR odometry building blocks.")
    app.include_router(api_router, prefix=API_PREFIX)
    app.include_router(dashboard_router)

    @app.exception_handler(SpecError)
    async def _spec_error(_request: Request, exc: SpecError):
        return _error(422, exc.message, exc.field)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, exc: RequestValidationError):
        first = exc.errors()[0] if exc.errors() else {"loc": (), "msg": "invalid request"}
        return _error(422, first["msg"], ".".join(str(p) for p in first["loc"]) or None)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_request: Request, exc: StarletteHTTPException):
        return _error(exc.status_code, str(exc.detail))

    @app.exception_handler(OperationalError)
    async def _database_down(_request: Request, _exc: OperationalError):
        return _error(503, "the database is unreachable; try again shortly")

    @app.exception_handler(Exception)
    async def _unexpected(_request: Request, _exc: Exception):
        return _error(500, "internal error")

    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["GET", "POST"],
                           allow_headers=["Authorization", "Content-Type"])
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_request_bytes)
    return app


app = create_app()
