"""Bearer-token authentication and the rule about where the server may listen.

The check is ASGI middleware rather than a route dependency so that it covers everything,
`/docs`, `/openapi.json` and unknown paths included (a stranger learns nothing, not even
which paths exist); only `/healthz` stays open for load balancers and orchestrators, and the
web page's shell (web.PAGE_PATH), which holds no data and asks the browser for the token.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
from collections.abc import Awaitable, Callable, MutableMapping
from pathlib import Path
from typing import Any

from .errors import error_body
from .web import PAGE_PATH

OPEN_PATHS = frozenset({"/healthz"})
Scope = MutableMapping[str, Any]
ASGIApp = Callable[[Scope, Callable[[], Awaitable[Any]], Callable[[Any], Awaitable[None]]], Any]


def load_token(path: str | Path) -> str:
    """The token in a file (surrounding whitespace dropped); ValueError if unreadable or empty."""
    try:
        token = Path(path).read_text().strip()
    except OSError as e:
        raise ValueError(f"cannot read {path}: {e.strerror}") from None
    if not token or any(c.isspace() for c in token):
        raise ValueError(f"{path} must hold one token with no spaces")
    return token


def is_loopback(host: str) -> bool:
    """Whether `host` reaches only this machine (127.0.0.0/8, ::1, localhost)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # another name: it may resolve to anything


def check_listen(host: str, token: str | None, insecure: bool) -> None:
    """ValueError unless the address is loopback, or a token guards it, or --insecure says so."""
    if not (is_loopback(host) or token or insecure):
        raise ValueError(
            f"refusing to listen on {host} without a token: anyone who reaches it could start "
            "jobs and read shards; pass --token-file FILE, or --insecure if the network is "
            "trusted"
        )


class BearerAuth:
    """401 for any request but OPEN_PATHS and PAGE_PATH without `Authorization: Bearer <token>`."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self.expected = token.encode()

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        path = scope.get("path", "")
        if scope["type"] == "http" and not (path in OPEN_PATHS or PAGE_PATH.fullmatch(path)):
            got = dict(scope.get("headers") or []).get(b"authorization", b"")
            scheme, _, credentials = got.strip().partition(b" ")
            # the scheme is case-insensitive (RFC 9110 11.1): "bearer" is "Bearer"
            ok = scheme.lower() == b"bearer" and hmac.compare_digest(
                credentials.strip(), self.expected
            )
            if not ok:
                detail = "a valid bearer token is required" if got else "no bearer token"
                body = json.dumps(
                    error_body(detail, "Authorization"), separators=(",", ":")
                ).encode()
                await send(
                    {
                        "type": "http.response.start",
                        "status": 401,
                        "headers": [
                            (b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"www-authenticate", b'Bearer realm="tcgen"'),
                        ],
                    }
                )
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)
