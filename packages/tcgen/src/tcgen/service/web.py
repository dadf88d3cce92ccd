"""The web page: `GET /` lists the jobs, `GET /jobs/{id}` shows one; both are the same HTML
shell, whose script (in `static/`, shipped in the package: no build step, nothing from another
host) draws the page from the `/v1` API.

The shell and its files hold no data, so they are the only paths besides `/healthz` that the
token check lets through (PAGE_PATH): a browser must load the page before it can ask for the
token, and everything the page shows comes from `/v1` with the token in its bearer header.
"""

from __future__ import annotations

import re
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

from .errors import ApiError

STATIC = Path(__file__).with_name("static")
PAGE_PATH = re.compile(r"/|/jobs/[0-9a-f]{12}|/static/[a-z][a-z0-9_-]*\.(?:js|css)")
# the page runs only its own script, talks only to this server and is never framed; the token
# it keeps in sessionStorage must not leak through a referrer or an injected script
PAGE_HEADERS = {
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; "
    "img-src 'self' blob: data:; connect-src 'self'; frame-ancestors 'none'; "
    "base-uri 'none'; form-action 'none'",
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
    "Cache-Control": "no-cache",
}


def mount(app: FastAPI) -> None:
    """Add the page's routes and its static files to the app."""
    shell = (STATIC / "index.html").read_text()

    def page() -> HTMLResponse:
        return HTMLResponse(shell, headers=PAGE_HEADERS)

    @app.get("/", include_in_schema=False)
    def jobs_page() -> HTMLResponse:
        return page()

    @app.get("/jobs/{job_id}", include_in_schema=False)
    def job_page(job_id: str) -> HTMLResponse:
        if not PAGE_PATH.fullmatch(f"/jobs/{job_id}"):
            raise ApiError(404, f"no job {job_id!r}", "id")
        return page()

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
