"""Real `tcgen serve` processes for the service, client and Ray tests, and the controllable
sample functions they hand it through the hidden --sample-fn.

A server listens on a free port of 127.0.0.1 only, writes its log to a file the failing test
prints, and is always stopped (SIGTERM, then SIGKILL of its whole process group, so no
worker outlives the test). Every wait is bounded.
"""

from __future__ import annotations

import contextlib
import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tcgen.config import GeneratorConfig
from tcgen.sample import Sample
from tcgen.shards.fake import fake_sample

TESTS_DIR = Path(__file__).resolve().parent
HOST = "127.0.0.1"
RES = "160x120"
DELAY_VAR = "TCGEN_TEST_SAMPLE_DELAY"  # seconds slow_* sample functions sleep
MARKER_VAR = "TCGEN_TEST_DIR"  # where crash_once leaves its marker


# --- sample functions (imported by the server's workers by name) ------------------------------


def slow_fake(config: GeneratorConfig, seed: int, k: int) -> Sample:
    """The synthetic sample, after a pause: a job that lasts long enough to act on."""
    time.sleep(float(os.environ.get(DELAY_VAR, "0.3")))
    return fake_sample(config, seed, k)


def slow_real(config: GeneratorConfig, seed: int, k: int) -> Sample:
    """The real generator, slowed down the same way."""
    from tcgen.generate import generate_sample

    time.sleep(float(os.environ.get(DELAY_VAR, "0.1")))
    return generate_sample(config, seed, k)


def crash_once(config: GeneratorConfig, seed: int, k: int) -> Sample:
    """Kills its worker process the first time it reaches scene 5 (mid-shard for shard sizes
    2..5), then behaves; the marker file says it happened."""
    marker = Path(os.environ[MARKER_VAR]) / f"crashed-{seed}"
    if k == 5 and not marker.exists():
        marker.touch()
        os._exit(9)
    return fake_sample(config, seed, k)


def fails_on_2(config: GeneratorConfig, seed: int, k: int) -> Sample:
    if k == 2:
        raise RuntimeError("no valid sample here")
    return fake_sample(config, seed, k)


# --- a small disk ---------------------------------------------------------------------------

SMALL_DISK = "2m"  # about 7 fake samples of 640x480 (290 KB each)


@contextlib.contextmanager
def small_disk(path: Path, size: str = SMALL_DISK) -> Iterator[Path]:
    """A real, tiny file system (tmpfs) mounted at `path` for the block, to fill for real; the
    test is skipped where mounting is not allowed (not root)."""
    path.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                             capture_output=True, text=True)  # fmt: skip
    if mounted.returncode != 0:
        import pytest  # here: the server's workers import this module too

        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def grow(path: Path, size: str = "64m") -> None:
    """Make room on a `small_disk`, as an operator clearing space would."""
    subprocess.run(["mount", "-o", f"remount,size={size}", str(path)], check=True)


# --- servers ---------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


class Response:
    def __init__(self, status: int, headers: dict[str, str], body: bytes) -> None:
        self.status = status
        self.headers = headers
        self.body = body

    def json(self) -> Any:
        return json.loads(self.body)


class Server:
    """One `tcgen serve` subprocess on DATA; `start()` returns once /healthz answers."""

    def __init__(
        self,
        data: Path,
        *args: str,
        workers: int | None = 2,  # None: the server's default ('auto')
        env: dict[str, str] | None = None,
        token: str | None = None,
    ) -> None:
        self.data = data
        self.args = args
        self.workers = workers
        self.env = env or {}
        self.token = token
        self.port = 0
        self.proc: subprocess.Popen[bytes] | None = None
        self.groups: list[int] = []  # process groups started, killed at stop
        self.log = data.parent / f"{data.name}-server.log"

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}"

    def start(self, timeout: float = 90) -> Server:
        self.port = free_port()
        cmd = [
            sys.executable, "-m", "tcgen.cli", "serve", "--host", HOST, "--port", str(self.port),
            "--data", str(self.data), "--log-level", "warning", *self.args,
        ]  # fmt: skip
        if self.workers is not None:
            cmd += ["--workers", str(self.workers)]
        path = os.pathsep.join(p for p in (str(TESTS_DIR), os.environ.get("PYTHONPATH")) if p)
        env = {**os.environ, "PYTHONPATH": path, **self.env}
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen(
                cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
            )
        self.groups.append(self.proc.pid)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited with {self.proc.returncode}\n{self.tail()}")
            with contextlib.suppress(OSError):
                if self.request("GET", "/healthz", timeout=2).status == 200:
                    return self
            time.sleep(0.1)
        raise TimeoutError(f"the server did not answer within {timeout} s\n{self.tail()}")

    def kill(self) -> None:
        """SIGKILL the server process alone, as a crash would; its workers are orphaned."""
        assert self.proc is not None
        self.proc.kill()
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        for pgid in self.groups:  # stray workers, e.g. those a SIGKILL orphaned
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pgid, signal.SIGKILL)
        self.groups.clear()

    def tail(self, n: int = 4000) -> str:
        try:
            return self.log.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    # --- requests ---------------------------------------------------------------------------

    def request(
        self,
        method: str,
        path: str,
        body: Any = None,
        *,
        raw: bytes | None = None,
        headers: dict[str, str] | None = None,
        token: str | None = None,
        timeout: float = 30,
    ) -> Response:
        """One request on a fresh connection; `path` is sent exactly as given."""
        h = dict(headers or {})
        data = raw
        if body is not None:
            data = json.dumps(body).encode()
        if data is not None:
            h.setdefault("Content-Type", "application/json")
        token = token or self.token
        if token:
            h.setdefault("Authorization", f"Bearer {token}")
        conn = http.client.HTTPConnection(HOST, self.port, timeout=timeout)
        try:
            conn.request(method, path, body=data, headers=h)
            r = conn.getresponse()
            return Response(r.status, {k.lower(): v for k, v in r.getheaders()}, r.read())
        finally:
            conn.close()

    def job(self, job_id: str) -> dict[str, Any]:
        r = self.request("GET", f"/v1/jobs/{job_id}")
        assert r.status == 200, r.body
        return r.json()

    def submit(self, n: int, **kw: Any) -> str:
        body = {"n": n, "config": {"resolution": RES}, **kw}
        r = self.request("POST", "/v1/jobs", body)
        assert r.status == 201, r.body
        return str(r.json()["id"])

    def wait_until(self, job_id: str, done: Any, timeout: float = 120) -> dict[str, Any]:
        """Poll the job until `done(status)` is true; returns that status."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self.job(job_id)
            if done(s):
                return s
            time.sleep(0.05)
        raise TimeoutError(f"job {job_id}: {s}\n{self.tail()}")

    def wait_state(self, job_id: str, *states: str, timeout: float = 120) -> dict[str, Any]:
        return self.wait_until(job_id, lambda s: s["state"] in states, timeout)


@contextlib.contextmanager
def running(data: Path, *args: str, **kw: Any) -> Iterator[Server]:
    server = Server(data, *args, **kw)
    try:
        yield server.start()
    finally:
        server.stop()
