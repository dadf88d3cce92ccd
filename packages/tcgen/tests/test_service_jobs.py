"""Durable jobs against a real `tcgen serve`: SIGKILL mid-job and restart on the same data
directory ends with every sample exactly once; cancel stops a job within seconds and keeps
its shards; two jobs run side by side on a fair share of the workers; 40 status requests at
once during a job all succeed; a failing generator fails the job with its error."""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
from service_helpers import DELAY_VAR, Server, running
from tcgen.config import GeneratorConfig
from tcgen.generate import generate_sample
from tcgen.shards import Manifest, open_shards, verify
from tcgen.shards.validate import inspect

CONFIG = GeneratorConfig(resolution=(160, 120))
SLOW_FAKE = ("--sample-fn", "service_helpers:slow_fake")


@pytest.fixture(scope="module")
def slow(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """A server whose samples take 0.3 s each: long enough to act on mid-job."""
    data = tmp_path_factory.mktemp("slow") / "data"
    with running(data, *SLOW_FAKE, env={DELAY_VAR: "0.3"}) as s:
        yield s


def scenes(job_dir: Path) -> list[int]:
    """Scenes of the listed shards, of a cancelled job too."""
    with open_shards(job_dir, allow_incomplete=True, note=lambda _: None) as s:
        return [x.scene_index for x in s]


def test_sigkill_mid_job_then_restart_resumes_exactly(tmp_path: Path) -> None:
    data, n = tmp_path / "data", 12
    first = Server(data, "--sample-fn", "service_helpers:slow_real", env={DELAY_VAR: "0.1"})
    second = Server(data)
    try:
        first.start()
        job_id = first.submit(n, shard_size=2, seed=4)
        first.wait_until(job_id, lambda s: s["progress"]["shards_done"] >= 1, timeout=120)
        first.kill()
        job_dir = data / "jobs" / job_id
        killed = Manifest.load(job_dir)
        assert killed is not None and not killed.complete, "the job ended before the kill"
        kept = {e.name: (job_dir / e.name).stat().st_mtime_ns for e in killed.shards}

        second.start()
        final = second.wait_state(job_id, "succeeded", "failed", timeout=180)
        assert final["state"] == "succeeded", final
        assert final["progress"]["done"] == n and final["progress"]["shards_done"] == n // 2
    finally:
        first.stop()
        second.stop()
    assert scenes(job_dir) == list(range(n))  # each sample once, in order
    report = inspect(str(job_dir))
    assert report.ok and report.samples == n, report.problems
    m = Manifest.load(job_dir)
    assert m is not None and m.complete
    for e in m.shards:
        verify(job_dir / e.name, e)
    assert {name: (job_dir / name).stat().st_mtime_ns for name in kept} == kept  # not rewritten
    assert not list(job_dir.glob(".*.tmp"))
    with open_shards(job_dir) as s:
        for k in range(n):
            assert s.get(k).equals(generate_sample(CONFIG, 4, k)), k


def test_cancel_mid_job_keeps_finished_shards(slow: Server) -> None:
    job_id = slow.submit(12, shard_size=2)
    slow.wait_until(job_id, lambda s: s["progress"]["shards_done"] >= 1, timeout=60)
    t0 = time.monotonic()
    r = slow.request("POST", f"/v1/jobs/{job_id}/cancel")
    assert r.status == 200 and r.json()["cancel_requested"] is True
    final = slow.wait_state(job_id, "cancelled", "succeeded", timeout=30)
    took = time.monotonic() - t0
    assert final["state"] == "cancelled" and took < 5, (final, took)
    shards = slow.request("GET", f"/v1/jobs/{job_id}/shards").json()
    assert 1 <= len(shards) < 6 and final["progress"]["shards_done"] == len(shards)
    job_dir = slow.data / "jobs" / job_id
    for s in shards:
        body = slow.request("GET", f"/v1/jobs/{job_id}/shards/{s['name']}").body
        assert len(body) == s["bytes"]
        verify(job_dir / s["name"], s)
    assert scenes(job_dir) == list(range(2 * len(shards)))
    assert inspect(str(job_dir)).ok
    assert not list(job_dir.glob(".*.tmp"))
    again = slow.request("POST", f"/v1/jobs/{job_id}/cancel")
    assert again.status == 200 and again.json()["state"] == "cancelled"


def test_two_jobs_share_the_workers_and_both_finish(slow: Server) -> None:
    a = slow.submit(8, shard_size=2, seed=1)
    slow.wait_until(a, lambda s: s["state"] == "running" and s["workers"] == 2, timeout=30)
    b = slow.submit(8, shard_size=2, seed=2)

    def both_running(_: Any) -> bool:
        sa, sb = slow.job(a), slow.job(b)
        return sa["state"] == sb["state"] == "running" and sa["workers"] == sb["workers"] == 1

    slow.wait_until(b, both_running, timeout=30)
    metrics = slow.request("GET", "/metrics").body.decode()
    assert f'tcgen_job_workers{{job="{a}"}} 1' in metrics
    assert f'tcgen_job_workers{{job="{b}"}} 1' in metrics
    for job_id, seed in ((a, 1), (b, 2)):
        final = slow.wait_state(job_id, "succeeded", "failed", timeout=60)
        assert final["state"] == "succeeded", final
        job_dir = slow.data / "jobs" / job_id
        assert scenes(job_dir) == list(range(8)) and inspect(str(job_dir)).ok
        assert Manifest.load(job_dir).seed == seed  # type: ignore[union-attr]


def test_forty_concurrent_status_requests(slow: Server) -> None:
    job_id = slow.submit(12, shard_size=3)
    slow.wait_state(job_id, "running", timeout=30)
    barrier = threading.Barrier(40)

    def one(_: int) -> tuple[int, float, str]:
        barrier.wait(10)
        t0 = time.perf_counter()
        r = slow.request("GET", f"/v1/jobs/{job_id}", timeout=30)
        return r.status, time.perf_counter() - t0, r.json()["state"]

    with ThreadPoolExecutor(40) as pool:
        got = list(pool.map(one, range(40)))
    assert [g[0] for g in got] == [200] * 40
    assert {g[2] for g in got} <= {"running", "succeeded"}
    latencies = sorted(g[1] for g in got)
    print(
        f"40 concurrent status requests: median {statistics.median(latencies) * 1000:.0f} ms, "
        f"max {latencies[-1] * 1000:.0f} ms"
    )
    slow.request("POST", f"/v1/jobs/{job_id}/cancel")
    slow.wait_state(job_id, "cancelled", "succeeded", timeout=30)


def test_a_failing_generator_fails_the_job(tmp_path: Path) -> None:
    with running(tmp_path / "data", "--sample-fn", "service_helpers:fails_on_2") as s:
        job_id = s.submit(4, shard_size=2)
        final = s.wait_state(job_id, "succeeded", "failed", timeout=60)
        assert final["state"] == "failed" and "no valid sample here" in final["error"], final
        assert final["progress"]["shards_done"] <= 1  # only shard 0 can be complete
        metrics = s.request("GET", "/metrics").body.decode()
        assert 'tcgen_jobs{state="failed"} 1' in metrics
