"""The Ray backend on a real local Ray instance (2 CPUs, loopback only, no dashboard): the
same bytes as the local backend for the same seed, a worker killed mid-shard retried with
each sample once, generator errors and cancellation, and `--backend ray` for both
`tcgen shard` and `tcgen serve` joining that instance by address."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="the ray extra is not installed: pip install 'tcgen[ray]'")

from service_helpers import DELAY_VAR, MARKER_VAR, RES, TESTS_DIR, running, small_disk  # noqa: E402
from tcgen.config import GeneratorConfig  # noqa: E402
from tcgen.jobs import DiskFullError, JobError, run_job  # noqa: E402
from tcgen.jobs_ray import run_job_ray  # noqa: E402
from tcgen.shards import Manifest, open_shards, verify  # noqa: E402
from tcgen.shards.fake import fake_sample  # noqa: E402
from tcgen.shards.validate import inspect  # noqa: E402

CONFIG = GeneratorConfig(resolution=(160, 120))
FAKE = GeneratorConfig(resolution=(64, 48))


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A local Ray instance; its workers import the tests' sample functions by name. Yields
    its address for the subprocesses that join it."""
    markers = tmp_path_factory.mktemp("markers")
    path = os.pathsep.join(p for p in (str(TESTS_DIR), os.environ.get("PYTHONPATH")) if p)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PYTHONPATH", path)  # inherited by the raylet, so by every worker
        mp.setenv(MARKER_VAR, str(markers))
        mp.setenv(DELAY_VAR, "0.3")
        mp.setenv("RAY_USAGE_STATS_ENABLED", "0")
        mp.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # bind to 127.0.0.1 only
        ray.init(
            address="local",
            num_cpus=2,
            include_dashboard=False,
            object_store_memory=128 * 1024**2,
            log_to_driver=False,
            configure_logging=False,
        )
        try:
            yield ray.get_runtime_context().gcs_address
        finally:
            ray.shutdown()


def scenes(job: Path) -> list[int]:
    with open_shards(job) as s:
        return [x.scene_index for x in s]


def shas(job: Path) -> list[tuple[str, str]]:
    m = Manifest.load(job)
    assert m is not None and m.complete
    return [(e.name, e.sha256) for e in m.shards]


def test_same_bytes_as_the_local_backend(cluster: str, tmp_path: Path) -> None:
    r = run_job_ray(tmp_path / "ray", 6, CONFIG, seed=7, shard_size=3, workers=2)
    assert r.state == "succeeded" and r.generated == 6
    run_job(tmp_path / "local", 6, CONFIG, seed=7, shard_size=3, workers=2)
    assert shas(tmp_path / "ray") == shas(tmp_path / "local")  # whole files, byte for byte
    assert inspect(str(tmp_path / "ray")).ok
    assert not list((tmp_path / "ray").glob(".*.tmp"))


def test_a_task_killed_mid_shard_is_retried(cluster: str, tmp_path: Path) -> None:
    job = tmp_path / "job"
    r = run_job_ray(
        job, 8, FAKE, seed=11, shard_size=4, workers=2, sample_fn="service_helpers:crash_once"
    )
    assert r.state == "succeeded"
    assert (Path(os.environ[MARKER_VAR]) / "crashed-11").exists()  # scene 5 killed a worker
    assert scenes(job) == list(range(8))
    m = Manifest.load(job)
    assert m is not None and [e.scenes for e in m.shards] == [(0, 3), (4, 7)]
    for e in m.shards:
        verify(job / e.name, e)
    with open_shards(job) as s:
        assert s.get(5).equals(fake_sample(FAKE, 11, 5))
    assert not list(job.glob(".*.tmp"))  # the killed attempt's temporary file is gone


def test_a_generator_error_fails_the_job_without_retries(cluster: str, tmp_path: Path) -> None:
    with pytest.raises(JobError, match=r"(?s)shard-000001.*no valid sample here"):
        run_job_ray(
            tmp_path / "job", 4, FAKE, shard_size=2, workers=1,
            sample_fn="service_helpers:fails_on_2",
        )  # fmt: skip
    m = Manifest.load(tmp_path / "job")
    assert m is not None and [e.name for e in m.shards] == ["shard-000000.mcap"]
    assert not list((tmp_path / "job").glob(".*.tmp"))


def test_cancel_keeps_finished_shards_and_resume_completes(cluster: str, tmp_path: Path) -> None:
    job = tmp_path / "job"
    seen: list[int] = []
    r = run_job_ray(
        job, 8, FAKE, shard_size=2, workers=1, sample_fn="service_helpers:slow_fake",
        progress=lambda p: seen.append(p.shards_done), should_stop=lambda: seen[-1] >= 1,
    )  # fmt: skip
    assert r.state == "cancelled"
    m = Manifest.load(job)
    assert m is not None and 1 <= len(m.shards) < 4
    assert not list(job.glob(".*.tmp"))
    r = run_job_ray(job, 8, FAKE, shard_size=2, sample_fn="tcgen.shards.fake:fake_sample")
    assert r.state == "succeeded" and r.generated == 8 - m.done
    assert scenes(job) == list(range(8))


def test_shard_command_joins_the_cluster(cluster: str, tmp_path: Path) -> None:
    out = tmp_path / "job"
    cmd = [
        sys.executable, "-m", "tcgen.cli", "shard", "--n", "4", "--shard-size", "2",
        "--resolution", RES, "--seed", "7", "--out", str(out), "--quiet",
        "--backend", "ray", "--ray-address", cluster,
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "4/4 samples in 2 shards" in r.stdout
    run_job(tmp_path / "local", 4, CONFIG, seed=7, shard_size=2, workers=1)
    assert shas(out) == shas(tmp_path / "local")


def test_serve_with_the_ray_backend(cluster: str, tmp_path: Path) -> None:
    args = ("--backend", "ray", "--ray-address", cluster)
    with running(tmp_path / "data", *args, workers=None) as s:  # workers: the cluster's CPUs
        job_id = s.submit(4, shard_size=2, seed=7)
        final = s.wait_state(job_id, "succeeded", "failed", timeout=180)
        assert final["state"] == "succeeded", (final, s.tail())
        listed = s.request("GET", f"/v1/jobs/{job_id}/shards").json()
        assert [x["scenes"] for x in listed] == [[0, 1], [2, 3]]
        job_dir = s.data / "jobs" / job_id
        assert scenes(job_dir) == list(range(4)) and inspect(str(job_dir)).ok
        metrics = s.request("GET", "/metrics").body.decode()
        assert "tcgen_samples_generated_total 4" in metrics and "tcgen_workers 2" in metrics


def test_a_full_disk_is_named(cluster: str, tmp_path: Path) -> None:
    """A Ray task that fills the disk: DiskFullError naming it, not a generator failure; the
    shards finished before it are listed and sound."""
    with small_disk(tmp_path / "disk") as disk:
        with pytest.raises(DiskFullError, match="no space left on the device writing"):
            run_job_ray(disk / "job", 12, GeneratorConfig(resolution=(640, 480)), shard_size=2,
                        workers=1, sample_fn="tcgen.shards.fake:fake_sample")  # fmt: skip
        m = Manifest.load(disk / "job")
        assert m is not None and len(m.shards) < 6
        for e in m.shards:
            verify(disk / "job" / e.name, e)
