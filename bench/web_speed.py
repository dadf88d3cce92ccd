"""The web page's speed goals, in headless Chromium against a real `tcgen serve` with a token.

    .venv/bin/python bench/web_speed.py [--jobs 100] [--runs 5] [--samples 12]
                                        [--chromium /usr/bin/chromium] [--screenshots docs/images]

1. The jobs page with --jobs finished jobs in the store (put there through JobStore, so none of
   them runs): from navigation to every row drawn, in a fresh browser context each run.
   Goal: under 1 s.
2. A preview PNG of a 320x240 sample (`GET /v1/jobs/{id}/samples/{k}/preview.png`) over a
   kept-alive connection: the first request of each sample (read from its shard and drawn),
   and a second one (the server's cache). Goal: under 200 ms.

With --screenshots DIR it also writes DIR/web-jobs.jpg (the jobs page while a job runs) and
DIR/web-gallery.jpg (the finished job's page), the pictures in the README.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import platform
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from playwright.sync_api import Browser, sync_playwright
from tcgen.config import GeneratorConfig
from tcgen.sample import SCHEMA_VERSION
from tcgen.service.states import JobState
from tcgen.service.store import JobStore
from tcgen.version import __version__

TOKEN = "bench-token"
HOST = "127.0.0.1"


def fill_store(data: Path, count: int) -> None:
    """`count` finished jobs, as a busy server's store would hold: most succeeded, some failed
    or cancelled (so nothing is queued for the server to run)."""
    data.mkdir(parents=True, exist_ok=True)
    store = JobStore(data)
    config = GeneratorConfig(resolution=(320, 240)).to_dict()
    start = time.time() - 3600 * count
    for i in range(count):
        n = 100 * (1 + i % 7)
        job = store.create(n, 50, i, config, __version__, SCHEMA_VERSION)
        created = start + 3600 * i  # one an hour, each done before the next
        store.move(job.id, JobState.RUNNING, created=created, started=created + 1)
        if i % 10 == 3:
            store.set_progress(job.id, n // 3, (n // 3) // 50)
            store.move(job.id, JobState.FAILED, finished=created + n / 6, error=(
                f"Traceback (most recent call last):\n  ...\nRuntimeError: scene {n // 3}: "
                "no valid sample after 50 tries"
            ))  # fmt: skip
        elif i % 10 == 7:
            store.set_progress(job.id, n // 2, (n // 2) // 50)
            store.move(job.id, JobState.CANCELLED, finished=created + n / 4)
        else:
            store.set_progress(job.id, n, -(-n // 50))
            store.move(job.id, JobState.SUCCEEDED, finished=created + n / 2)
    store.close()


class Serve:
    """`tcgen serve` on a free loopback port, with a token, stopped on exit."""

    def __init__(self, data: Path, workers: int) -> None:
        with socket.socket() as s:
            s.bind((HOST, 0))
            self.port = s.getsockname()[1]
        token_file = data.parent / "token"
        token_file.write_text(TOKEN)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tcgen.cli", "serve", "--host", HOST, "--port", str(self.port),
             "--data", str(data), "--workers", str(workers), "--token-file", str(token_file),
             "--log-level", "warning"],
        )  # fmt: skip
        self.conn = http.client.HTTPConnection(HOST, self.port, timeout=60)
        deadline = time.monotonic() + 60
        while True:
            try:
                if self.get("/healthz")[0] == 200:
                    break
            except OSError:
                self.conn.close()
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError("tcgen serve did not start")
            time.sleep(0.2)

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}"

    def call(self, method: str, path: str, body: Any = None) -> tuple[int, bytes]:
        headers = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
        data = None if body is None else json.dumps(body)
        try:
            self.conn.request(method, path, data, headers)
            r = self.conn.getresponse()
        except ConnectionError:  # idle past the keep-alive: the server closed the connection
            self.conn.close()
            self.conn.request(method, path, data, headers)
            r = self.conn.getresponse()
        return r.status, r.read()

    def get(self, path: str) -> tuple[int, bytes]:
        return self.call("GET", path)

    def submit(self, n: int, shard_size: int, seed: int) -> str:
        status, body = self.call("POST", "/v1/jobs", {
            "n": n, "shard_size": shard_size, "seed": seed, "config": {"resolution": "320x240"}
        })  # fmt: skip
        assert status == 201, body
        return str(json.loads(body)["id"])

    def wait(self, job_id: str, *states: str) -> dict[str, Any]:
        while True:
            job = json.loads(self.get(f"/v1/jobs/{job_id}")[1])
            if job["state"] in states:
                return job
            time.sleep(0.2)

    def stop(self) -> None:
        self.conn.close()
        self.proc.terminate()
        self.proc.wait(30)


def render_times(browser: Browser, url: str, rows: int, runs: int) -> list[tuple[float, float]]:
    """(seconds measured here, seconds by the page's performance.now()) from navigation to
    `rows` rows drawn (checked at every animation frame), once per fresh context."""
    out = []
    for _ in range(runs):
        ctx = browser.new_context(viewport={"width": 1280, "height": 900})
        page = ctx.new_page()
        start = time.perf_counter()
        page.goto(f"{url}/#token={TOKEN}", wait_until="commit")
        drawn = page.wait_for_function(
            "rows => document.querySelectorAll('#jobs tbody tr[data-id]').length >= rows"
            " && performance.now()",  # since the navigation started, by the page's clock
            arg=rows,
            polling="raf",
        )
        out.append((time.perf_counter() - start, drawn.json_value() / 1000))
        ctx.close()
    return out


def preview_times(serve: Serve, job_id: str, n: int) -> tuple[list[float], list[float], int]:
    """Seconds per preview request, first and second time of each sample; the PNG's bytes."""
    first, again, size = [], [], 0
    for rounds in (first, again):
        for k in range(n):
            start = time.perf_counter()
            status, png = serve.get(f"/v1/jobs/{job_id}/samples/{k}/preview.png")
            rounds.append(time.perf_counter() - start)
            assert status == 200 and png[:4] == b"\x89PNG", status
            size = max(size, len(png))
    return first, again, size


def screenshots(browser: Browser, serve: Serve, done_id: str, out: Path) -> None:
    """The jobs page while a job runs, and the finished job's page with its gallery."""
    out.mkdir(parents=True, exist_ok=True)
    running = serve.submit(2000, 100, 7)
    serve.wait(running, "running")
    ctx = browser.new_context(viewport={"width": 1280, "height": 860}, device_scale_factor=1)
    page = ctx.new_page()
    page.goto(f"{serve.url}/#token={TOKEN}")
    page.wait_for_selector(f"#job-{running}[data-state=running]")
    page.wait_for_timeout(4000)  # a few polls: the rate and the time left settle
    page.screenshot(path=out / "web-jobs.jpg", type="jpeg", quality=75)
    serve.call("POST", f"/v1/jobs/{running}/cancel")
    page.set_viewport_size({"width": 1280, "height": 1500})
    page.goto(f"{serve.url}/jobs/{done_id}")
    page.wait_for_function(
        "() => [...document.querySelectorAll('#gallery img.preview')].slice(0, 6)"
        ".every(img => img.complete && img.naturalWidth > 0)"
    )
    page.screenshot(path=out / "web-gallery.jpg", type="jpeg", quality=75)
    ctx.close()


def summary(xs: list[float]) -> str:
    ms = sorted(1000 * x for x in xs)
    return f"median {statistics.median(ms):.0f} ms, max {ms[-1]:.0f} ms (n={len(ms)})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=100)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--samples", type=int, default=12, help="samples of the 320x240 job")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    ap.add_argument("--screenshots", type=Path, default=None)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        data = Path(tmp) / "data"
        fill_store(data, args.jobs)
        browser = p.chromium.launch(executable_path=args.chromium, headless=True)
        serve = Serve(data, workers=2)
        try:
            print(f"chromium {browser.version}")
            render_times(browser, serve.url, args.jobs, 1)  # warm-up: the browser's caches
            times = render_times(browser, serve.url, args.jobs, args.runs)
            print(f"jobs page, {args.jobs} jobs, navigation to every row drawn:")
            print(f"  measured here {summary([t for t, _ in times])}  (goal < 1000 ms)")
            print(f"  by the page's clock {summary([t for _, t in times])}")
            job_id = serve.submit(args.samples, 4, 1)
            serve.wait(job_id, "succeeded")
            first, again, size = preview_times(serve, job_id, args.samples)
            print(f"preview.png at 320x240, first request: {summary(first)}  (goal < 200 ms)")
            print(
                f"preview.png at 320x240, cached: {summary(again)}; PNG up to {size / 1e3:.0f} kB"
            )
            if args.screenshots:
                screenshots(browser, serve, job_id, args.screenshots)
                print(f"screenshots in {args.screenshots}")
        finally:
            serve.stop()
            browser.close()


if __name__ == "__main__":
    main()
