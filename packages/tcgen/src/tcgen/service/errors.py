"""Every error the API returns has one shape, `{"detail": "...", "field": "..." | null}`, so a
client (or a person reading curl output) always learns which input was wrong."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from ..echo import ECHO_LIMIT, echo


class ApiError(Exception):
    """An error response: HTTP status, message, and the request field it is about."""

    def __init__(self, status: int, detail: str, field: str | None = None) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.field = field


def error_body(detail: str, field: str | None = None) -> dict[str, Any]:
    return {"detail": detail, "field": field}


def _field(loc: tuple[Any, ...]) -> str:
    """('body', 'config', 'parts') -> 'config.parts'; the body itself is 'body'."""
    # a key is input too: a client's 1 MB key must not come back as the field's name
    parts = (
        [str(p)[:ECHO_LIMIT] for p in loc[1:]]
        if loc and loc[0] in ("body", "query", "path")
        else []
    )
    return ".".join(parts) or (str(loc[0]) if loc else "body")


def install(app: FastAPI) -> None:
    """Register the handlers that give every error that shape."""

    @app.exception_handler(ApiError)
    async def api_error(_: Request, e: ApiError) -> JSONResponse:
        return JSONResponse(error_body(e.detail, e.field), status_code=e.status)

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, e: RequestValidationError) -> JSONResponse:
        err = e.errors()[0]
        field = _field(tuple(err.get("loc", ())))
        if err.get("type") == "json_invalid":
            return JSONResponse(error_body("the body is not valid JSON", "body"), 400)
        detail = f"{field}: {err.get('msg', 'invalid')}"
        if "input" in err and err.get("type") not in ("missing", "extra_forbidden"):
            detail += f" (got {echo(err['input'])})"
        if err.get("type") == "extra_forbidden":
            detail = f"{field}: unknown field"
        return JSONResponse(error_body(detail, field), 422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, e: StarletteHTTPException) -> JSONResponse:
        headers = dict(e.headers or {})
        if e.status_code == 405:  # Starlette lists one route's methods; a path may have several
            headers["Allow"] = ", ".join(allowed_methods(request))
        return JSONResponse(error_body(str(e.detail)), e.status_code, headers=headers)


def allowed_methods(request: Request) -> list[str]:
    """Every method some route serves at the request's path."""
    methods: set[str] = set()
    for route in request.app.router.routes:
        match, _ = route.matches(request.scope)
        if match != Match.NONE:
            methods |= set(getattr(route, "methods", None) or ())
    return sorted(methods)
