"""App-wide request guards, as ASGI middleware so that they cover every route (those added
later too, a web page's included): a cap on the request body, and a check of the Host header.

The body cap: without it a client could post gigabytes, and the 422 that FastAPI builds would
echo them back. The Host check: a server on a loopback address needs no token (only this
machine reaches it), but a page on another site can still reach it through DNS rebinding (its
name re-pointed at 127.0.0.1), and the browser then sends that site's name as Host. Refusing
any Host but this machine's names closes that door; `--allowed-host` adds names.
"""

from __future__ import annotations

import ipaddress
import json
from collections.abc import Iterable
from typing import Any

from ..echo import echo
from .errors import error_body

MAX_BODY_BYTES = 1 << 20  # 1 MiB: a job request is a few hundred bytes
LOOPBACK_NAMES = frozenset({"localhost"})
Scope = dict[str, Any]


async def send_error(send: Any, status: int, detail: str, field: str | None) -> None:
    """One JSON error response, the API's one error shape, straight from the middleware."""
    body = json.dumps(error_body(detail, field), separators=(",", ":")).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class BodyLimit:
    """413 for a request whose body is over `limit` bytes, by its Content-Length or, streamed
    without one, as soon as it passes the limit; the body is never echoed."""

    def __init__(self, app: Any, limit: int = MAX_BODY_BYTES) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            await self._refuse(send)
            return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:  # read it all here (at most `limit`), then hand it on
            message = await receive()
            if message["type"] != "http.request":
                break
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            more = message.get("more_body", False)
            if size > self.limit:
                await self._refuse(send)
                return
        body = b"".join(chunks)
        sent = False

        async def replay() -> dict[str, Any]:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _refuse(self, send: Any) -> None:
        await send_error(send, 413, f"the request body is over the {self.limit} byte limit", "body")


def host_name(header: bytes) -> str:
    """The name in a Host header, without its port: 'a.b:8000' -> 'a.b', '[::1]:80' -> '::1'."""
    host = header.decode("latin-1").strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def is_loopback_name(name: str) -> bool:
    if name in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


class HostCheck:
    """400 for a request whose Host is neither a loopback name nor one of `allowed`."""

    def __init__(self, app: Any, allowed: Iterable[str] = ()) -> None:
        self.app = app
        self.allowed = frozenset(h.lower() for h in allowed)

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] in ("http", "websocket"):
            header = dict(scope.get("headers") or []).get(b"host")
            name = host_name(header) if header else ""
            if not (is_loopback_name(name) or name in self.allowed):
                detail = (
                    f"host {echo(name)} is not allowed: this server answers to its loopback "
                    "names"
                    + (f" and {', '.join(sorted(self.allowed))}" if self.allowed else "")
                    + " (tcgen serve --allowed-host NAME adds one)"
                )
                await send_error(send, 400, detail, "Host")
                return
        await self.app(scope, receive, send)
