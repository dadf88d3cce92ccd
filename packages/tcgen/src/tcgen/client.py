"""A small client for `tcgen serve`, on the standard library only (no HTTP dependency).

    from tcgen.client import Client
    c = Client("http://127.0.0.1:8000")
    job = c.submit(1000, config={"resolution": "320x240"})
    c.wait(job["id"], progress=lambda s: print(s["progress"]))
    c.download(job["id"], "data/job")      # shards checked against their sha256, plus a manifest

Every error the server returns becomes an `APIError` carrying its status and the field named.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .shards import Manifest, ShardEntry
from .shards.reader import sha256_file

DEFAULT_URL = "http://127.0.0.1:8000"
TERMINAL = ("succeeded", "failed", "cancelled")
CHUNK = 1 << 20


class APIError(RuntimeError):
    """An error answer from the server (or none at all: status 0)."""

    def __init__(self, status: int, detail: str, field: str | None = None) -> None:
        where = f" [{field}]" if field else ""
        super().__init__(f"HTTP {status}{where}: {detail}" if status else detail)
        self.status = status
        self.detail = detail
        self.field = field


class Client:
    def __init__(self, url: str = DEFAULT_URL, token: str | None = None, timeout: float = 30.0):
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = timeout

    # --- transport ------------------------------------------------------------------------

    def _open(self, method: str, path: str, body: Any = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            return urllib.request.urlopen(req, timeout=self.timeout)
        except urllib.error.HTTPError as e:
            try:
                err = json.loads(e.read() or b"{}")
            except ValueError:
                err = {}
            raise APIError(e.code, str(err.get("detail") or e.reason), err.get("field")) from None
        except (urllib.error.URLError, OSError) as e:
            reason = getattr(e, "reason", e)
            raise APIError(0, f"cannot reach {self.url}: {reason}") from None

    def _json(self, method: str, path: str, body: Any = None) -> Any:
        with self._open(method, path, body) as r:
            return json.loads(r.read())

    @staticmethod
    def _id(job_id: str) -> str:
        return urllib.parse.quote(job_id, safe="")

    # --- the API --------------------------------------------------------------------------

    def health(self) -> dict[str, Any]:
        return self._json("GET", "/healthz")

    def metrics(self) -> str:
        with self._open("GET", "/metrics") as r:
            return r.read().decode()

    def submit(
        self,
        n: int,
        *,
        shard_size: int | None = None,
        seed: int | None = None,
        config: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Queue a job; returns `{id, state}`."""
        body: dict[str, Any] = {"n": n}
        if shard_size is not None:
            body["shard_size"] = shard_size
        if seed is not None:
            body["seed"] = seed
        if config:
            body["config"] = config
        return self._json("POST", "/v1/jobs", body)

    def jobs(self, state: str | None = None) -> list[dict[str, Any]]:
        query = f"?state={urllib.parse.quote(state)}" if state else ""
        return self._json("GET", f"/v1/jobs{query}")

    def status(self, job_id: str) -> dict[str, Any]:
        return self._json("GET", f"/v1/jobs/{self._id(job_id)}")

    def cancel(self, job_id: str) -> dict[str, Any]:
        return self._json("POST", f"/v1/jobs/{self._id(job_id)}/cancel")

    def shards(self, job_id: str) -> list[dict[str, Any]]:
        return self._json("GET", f"/v1/jobs/{self._id(job_id)}/shards")

    def wait(
        self,
        job_id: str,
        *,
        poll: float = 1.0,
        timeout: float | None = None,
        progress: Callable[[dict[str, Any]], None] | None = None,
    ) -> dict[str, Any]:
        """Poll until the job is succeeded, failed or cancelled; returns its last status.
        TimeoutError after `timeout` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            s = self.status(job_id)
            if progress:
                progress(s)
            if s["state"] in TERMINAL:
                return s
            if deadline is not None and time.monotonic() >= deadline:
                raise TimeoutError(f"job {job_id} is still {s['state']} after {timeout} s")
            time.sleep(poll)

    def download_shard(self, job_id: str, entry: dict[str, Any], out_dir: str | Path) -> Path:
        """Stream one shard to `out_dir` (temporary name, sha256 check, rename)."""
        name = Path(entry["name"]).name  # the server lists plain names; never trust a path
        path = Path(out_dir) / name
        tmp = path.with_name(f".{name}.{os.getpid()}.tmp")
        h = hashlib.sha256()
        try:
            with (
                self._open("GET", f"/v1/jobs/{self._id(job_id)}/shards/{name}") as r,
                open(tmp, "wb") as f,
            ):
                while block := r.read(CHUNK):
                    h.update(block)
                    f.write(block)
                f.flush()
                os.fsync(f.fileno())
            if h.hexdigest() != entry["sha256"]:
                raise APIError(0, f"{name}: sha256 {h.hexdigest()} is not {entry['sha256']}")
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return path

    def download(self, job_id: str, out_dir: str | Path) -> Manifest:
        """Fetch every listed shard not already in `out_dir` with the right sha256, and write
        the job's manifest there, so `tcgen inspect` and `open_shards` see a job directory.
        Run it again to resume, or to fetch what a still running job has added since."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        job = self.status(job_id)
        entries = self.shards(job_id)
        for e in entries:
            path = out / Path(e["name"]).name
            fresh = path.exists() and path.stat().st_size == e["bytes"]
            if not (fresh and sha256_file(path) == e["sha256"]):
                self.download_shard(job_id, e, out)
        manifest = Manifest(
            generator=job["generator"],
            schema_version=job["schema_version"],
            seed=job["seed"],
            n=job["n"],
            shard_size=job["shard_size"],
            config=job["config"],
            shards=[ShardEntry.from_dict(e) for e in entries],
        )
        manifest.save(out)
        return manifest
