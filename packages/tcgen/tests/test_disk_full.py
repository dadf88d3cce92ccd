"""A full disk, for real (a 2 MB tmpfs mounted for the test; root only): `tcgen shard` and the
server name it, keep the shards finished before it, and resume once there is room
(`POST /v1/jobs/{id}/retry` for a failed job)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from service_helpers import DELAY_VAR, grow, running, small_disk
from tcgen.shards import Manifest, verify

FAKE = "tcgen.shards.fake:fake_sample"


def test_tcgen_shard_names_a_full_disk_and_resumes(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk") as disk:
        out = disk / "job"
        cmd = [sys.executable, "-m", "tcgen.cli", "shard", "--n", "12", "--shard-size", "2",
               "--resolution", "640x480", "--workers", "1", "--sample-fn", FAKE, "--quiet",
               "--out", str(out)]  # fmt: skip
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert run.returncode == 1, run.stderr
        assert "Traceback" not in run.stderr
        assert "tcgen shard: failed: no space left on the device writing" in run.stderr
        m = Manifest.load(out)
        assert m is not None and 0 < len(m.shards) < 6
        for e in m.shards:
            verify(out / e.name, e)
        assert not list(out.glob(".shard-*.tmp"))  # the half-written shard is gone
        kept = {e.name: (out / e.name).stat().st_mtime_ns for e in m.shards}
        grow(disk)
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr
        m = Manifest.load(out)
        assert m is not None and m.complete
        assert {n: (out / n).stat().st_mtime_ns for n in kept} == kept


def test_server_fails_the_job_by_name_and_retries_it(tmp_path: Path) -> None:
    data = tmp_path / "data"
    with (
        small_disk(data / "jobs") as jobs,
        running(data, "--sample-fn", "service_helpers:slow_fake", env={DELAY_VAR: "0"}) as server,
    ):
        job_id = server.submit(12, shard_size=2, config={"resolution": "640x480"})
        failed = server.wait_state(job_id, "succeeded", "failed")
        assert failed["state"] == "failed"
        assert failed["error"].startswith("no space left on the device writing"), failed["error"]
        assert "internal error" not in failed["error"]
        kept = Manifest.load(jobs / job_id)
        assert kept is not None and 0 < len(kept.shards) < 6
        mtimes = {e.name: os.stat(jobs / job_id / e.name).st_mtime_ns for e in kept.shards}

        grow(jobs)  # the operator makes room, then retries
        r = server.request("POST", f"/v1/jobs/{job_id}/retry")
        assert r.status == 200 and r.json()["state"] in ("queued", "running"), r.body
        assert r.json()["error"] is None
        done = server.wait_state(job_id, "succeeded", "failed")
        assert done["state"] == "succeeded", done
        assert done["progress"]["done"] == 12
        assert {n: os.stat(jobs / job_id / n).st_mtime_ns for n in mtimes} == mtimes

        again = server.request("POST", f"/v1/jobs/{job_id}/retry")
        assert again.status == 409
        assert again.json() == {
            "detail": f"job {job_id} is succeeded, only a failed job is retried",
            "field": "id",
        }
        assert server.request("POST", "/v1/jobs/0123456789ab/retry").status == 404
        assert "Traceback" not in server.tail(100_000)
