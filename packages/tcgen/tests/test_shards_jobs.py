"""The job runner with the synthetic sample: resume, refusal to mix jobs, worker recycling and
crash recovery, cancellation."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from tcgen.config import GeneratorConfig
from tcgen.jobs import JobError, JobMismatchError, Progress, run_job
from tcgen.sample import Sample
from tcgen.shards import Manifest, open_shards
from tcgen.shards.fake import fake_sample
from tcgen.shards.validate import inspect

CONFIG = GeneratorConfig(resolution=(64, 48))
FAKE = "tcgen.shards.fake:fake_sample"


def crash_once(config: GeneratorConfig, seed: int, k: int) -> Sample:
    """Kills its worker process the first time it meets scene 3 (marker file in TCGEN_TEST_DIR)."""
    marker = Path(os.environ["TCGEN_TEST_DIR"]) / "crashed"
    if k == 3 and not marker.exists():
        marker.touch()
        os._exit(9)
    return fake_sample(config, seed, k)


def crash_always(config: GeneratorConfig, seed: int, k: int) -> Sample:
    if k == 2:
        os._exit(9)
    return fake_sample(config, seed, k)


def raise_on_1(config: GeneratorConfig, seed: int, k: int) -> Sample:
    if k == 1:
        raise RuntimeError("no valid sample")
    return fake_sample(config, seed, k)


def scenes(job: Path) -> list[int]:
    with open_shards(job) as s:
        return [x.scene_index for x in s]


def test_job_writes_manifest_and_reports_progress(tmp_path: Path) -> None:
    seen: list[Progress] = []
    r = run_job(
        tmp_path / "j",
        7,
        CONFIG,
        seed=2,
        shard_size=3,
        workers=2,
        sample_fn=FAKE,
        progress=seen.append,
    )
    assert r.state == "succeeded" and r.generated == 7
    m = Manifest.load(tmp_path / "j")
    assert m is not None and m.complete and m.n == 7 and m.seed == 2
    assert [(e.name, e.scenes, e.count) for e in m.shards] == [
        ("shard-000000.mcap", (0, 2), 3),
        ("shard-000001.mcap", (3, 5), 3),
        ("shard-000002.mcap", (6, 6), 1),
    ]
    assert seen[-1].done == 7 and seen[-1].shards_done == 3 and seen[-1].total == 7
    assert inspect(str(tmp_path / "j")).ok
    assert not list((tmp_path / "j").glob(".*.tmp"))


def test_cancel_then_resume(tmp_path: Path) -> None:
    job = tmp_path / "j"
    seen: list[Progress] = []
    r = run_job(
        job,
        12,
        CONFIG,
        shard_size=2,
        workers=2,
        sample_fn=FAKE,
        progress=seen.append,
        should_stop=lambda: bool(seen) and seen[-1].shards_done >= 2,
    )
    assert r.state == "cancelled"
    done = Manifest.load(job)
    assert done is not None and 2 <= len(done.shards) < 6
    kept = {e.name: e.sha256 for e in done.shards}
    r = run_job(job, 12, CONFIG, shard_size=2, workers=1, sample_fn=FAKE)
    assert r.state == "succeeded" and r.generated == 12 - done.done
    m = Manifest.load(job)
    assert m is not None and m.complete
    assert {e.name: e.sha256 for e in m.shards if e.name in kept} == kept  # kept, not redone
    assert scenes(job) == list(range(12))


def test_refuses_another_job(tmp_path: Path) -> None:
    job = tmp_path / "j"
    run_job(job, 4, CONFIG, seed=0, shard_size=2, workers=1, sample_fn=FAKE)
    before = sorted((p.name, p.stat().st_mtime_ns) for p in job.iterdir())
    for kw in (
        {"seed": 1},
        {"n": 5},
        {"shard_size": 3},
        {"config": GeneratorConfig(resolution=(64, 48), noise="none")},
    ):
        args = {"n": 4, "config": CONFIG, "seed": 0, "shard_size": 2, **kw}
        with pytest.raises(JobMismatchError, match=next(iter(kw))):
            run_job(job, workers=1, sample_fn=FAKE, **args)  # type: ignore[arg-type]
    assert sorted((p.name, p.stat().st_mtime_ns) for p in job.iterdir()) == before


def test_workers_recycled(tmp_path: Path) -> None:
    r = run_job(tmp_path / "j", 6, CONFIG, shard_size=6, workers=1, sample_fn=FAKE, recycle_after=2)
    assert r.state == "succeeded" and scenes(tmp_path / "j") == list(range(6))


def test_worker_crash_is_survived(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TCGEN_TEST_DIR", str(tmp_path))
    r = run_job(tmp_path / "j", 6, CONFIG, shard_size=3, workers=2, sample_fn=crash_once)
    assert r.state == "succeeded" and (tmp_path / "crashed").exists()
    assert scenes(tmp_path / "j") == list(range(6))
    with open_shards(tmp_path / "j") as s:
        assert s.get(3).equals(fake_sample(CONFIG, 0, 3))


def test_a_sample_that_always_crashes_fails_the_job(tmp_path: Path) -> None:
    with pytest.raises(JobError, match="sample 2 killed two worker"):
        run_job(tmp_path / "j", 4, CONFIG, shard_size=1, workers=1, sample_fn=crash_always)
    m = Manifest.load(tmp_path / "j")
    assert m is not None and [e.scenes for e in m.shards] == [(0, 0), (1, 1)]
    assert not list((tmp_path / "j").glob(".*.tmp"))


def test_generator_error_fails_with_its_traceback(tmp_path: Path) -> None:
    with pytest.raises(JobError, match=r"(?s)sample 1 failed.*no valid sample"):
        run_job(tmp_path / "j", 3, CONFIG, shard_size=3, workers=1, sample_fn=raise_on_1)


def test_bad_arguments(tmp_path: Path) -> None:
    for n in (0, -5):
        with pytest.raises(ValueError, match="positive"):
            run_job(tmp_path / "j", n, CONFIG, sample_fn=FAKE)
    (tmp_path / "file").write_text("x")
    with pytest.raises(JobError, match="not a directory"):
        run_job(tmp_path / "file" / "j", 2, CONFIG, sample_fn=FAKE)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]
