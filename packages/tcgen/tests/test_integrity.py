"""Nothing corrupt is kept or served as good: a resume re-hashes every kept shard, and the
server checks a listed shard's size and sha256 before it streams it (409 damaged, 410 gone)."""

from __future__ import annotations

import os
from pathlib import Path

from service_helpers import DELAY_VAR, running
from tcgen.config import GeneratorConfig
from tcgen.jobs import run_job
from tcgen.shards import Manifest, sha256_file
from tcgen.shards.validate import inspect

CONFIG = GeneratorConfig(resolution=(64, 48))
FAKE = "tcgen.shards.fake:fake_sample"


def _flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))


def test_resume_regenerates_a_kept_shard_whose_sha256_differs(tmp_path: Path) -> None:
    job = tmp_path / "job"
    run_job(job, 6, CONFIG, shard_size=2, workers=1, sample_fn=FAKE)
    shard = job / "shard-000001.mcap"
    good = shard.read_bytes()
    _flip(shard, len(good) // 2)  # same size: only the sha256 tells
    logged: list[str] = []
    result = run_job(job, 6, CONFIG, shard_size=2, workers=1, sample_fn=FAKE, log=logged.append)
    assert result.state == "succeeded" and result.generated == 2  # that shard, and only it
    assert shard.read_bytes() == good
    assert len(logged) == 1 and "shard-000001.mcap" in logged[0] and "sha256" in logged[0]
    assert inspect(job).ok


def test_server_refuses_to_serve_a_damaged_or_missing_shard(tmp_path: Path) -> None:
    fake = ("--sample-fn", "service_helpers:slow_fake")
    with running(tmp_path / "data", *fake, env={DELAY_VAR: "0"}) as server:
        job_id = server.submit(6, shard_size=2)
        assert server.wait_state(job_id, "succeeded", "failed")["state"] == "succeeded"
        job = tmp_path / "data" / "jobs" / job_id
        entries = {e.name: e for e in (Manifest.load(job) or Manifest).shards}  # type: ignore[union-attr]
        url = f"/v1/jobs/{job_id}/shards/"
        assert server.request("GET", url + "shard-000000.mcap").status == 200

        path = job / "shard-000000.mcap"  # served once, then damaged: the cache must not hold
        _flip(path, entries[path.name].bytes // 2)
        os.utime(path, ns=(1, 1))  # a new mtime, whatever the file system's resolution
        assert sha256_file(path) != entries[path.name].sha256
        for method in ("GET", "HEAD"):
            r = server.request(method, url + path.name)
            assert r.status == 409, r.body
        r = server.request("GET", url + path.name)
        assert r.headers["content-type"] == "application/json"
        assert r.json() == {
            "detail": f"job {job_id}: shard {path.name} is damaged on disk (its sha256 is not "
            "the manifest's)",
            "field": "name",
        }

        truncated = job / "shard-000001.mcap"
        truncated.write_bytes(truncated.read_bytes()[:-10])
        r = server.request("GET", url + truncated.name)
        assert r.status == 409 and "bytes, the manifest says" in r.json()["detail"]

        (job / "shard-000002.mcap").unlink()
        r = server.request("GET", url + "shard-000002.mcap")
        assert r.status == 410 and "gone from the disk" in r.json()["detail"]
        assert "Traceback" not in server.tail(100_000)
