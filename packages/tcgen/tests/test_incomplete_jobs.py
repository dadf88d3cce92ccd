"""An interrupted job is not a dataset: readers refuse it unless told, and `tcgen inspect` fails
a directory that cannot show it is whole (no manifest, a shard missing from the middle)."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
from tcgen.cli import main
from tcgen.config import GeneratorConfig
from tcgen.jobs import Progress, run_job
from tcgen.shards import (
    MANIFEST_NAME,
    IncompleteJobError,
    IncompleteJobWarning,
    open_shards,
    read_sample,
    resolve_shards,
)

CONFIG = GeneratorConfig(resolution=(64, 48))
FAKE = "tcgen.shards.fake:fake_sample"


@pytest.fixture
def interrupted(tmp_path: Path) -> Path:
    """A job of 12 stopped after 2 of its 6 shards, as a kill would leave it."""
    job = tmp_path / "job"
    seen: list[Progress] = []
    result = run_job(
        job, 12, CONFIG, shard_size=2, workers=1, sample_fn=FAKE, progress=seen.append,
        should_stop=lambda: bool(seen) and seen[-1].shards_done >= 2,
    )  # fmt: skip
    assert result.state == "cancelled" and not result.manifest.complete
    return job


def test_readers_refuse_an_incomplete_job(interrupted: Path) -> None:
    with pytest.raises(IncompleteJobError) as e:
        resolve_shards(interrupted)
    listed = e.value.listed
    assert 4 <= listed < 12 and e.value.expected == 12
    assert f"lists {listed} of its 12 samples" in str(e.value)
    assert str(e.value).startswith(str(interrupted / MANIFEST_NAME))
    assert pickle.loads(pickle.dumps(e.value)).listed == listed
    with pytest.raises(IncompleteJobError):
        open_shards([interrupted])


def test_allowed_it_reads_what_is_there_and_says_so(interrupted: Path) -> None:
    notes: list[str] = []
    paths = resolve_shards(interrupted, allow_incomplete=True, note=notes.append)
    with open_shards(paths) as s:
        n = len(s)
    assert notes == [f"{interrupted}: reading an incomplete job, {n} of its 12 samples"]
    with pytest.warns(IncompleteJobWarning, match=f"{n} of its 12"):
        resolve_shards(interrupted, allow_incomplete=True)
    assert read_sample(interrupted, 0).scene_index == 0  # one sample by index: it is there


def test_inspect_fails_a_directory_without_a_manifest(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    job = tmp_path / "job"
    run_job(job, 6, CONFIG, shard_size=2, workers=1, sample_fn=FAKE)
    assert main(["inspect", str(job)]) == 0
    (job / MANIFEST_NAME).unlink()
    (job / "shard-000001.mcap").unlink()  # scenes 2 and 3
    capsys.readouterr()
    assert main(["inspect", str(job)]) == 1
    captured = capsys.readouterr()
    assert f"no {MANIFEST_NAME}" in captured.err
    assert "scenes 2..3 (seed 0) are in no shard" in captured.err
    assert captured.out.rstrip().endswith("FAILED")


def test_inspect_names_a_listed_shard_that_is_gone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    job = tmp_path / "job"
    run_job(job, 6, CONFIG, shard_size=2, workers=1, sample_fn=FAKE)
    (job / "shard-000001.mcap").unlink()
    assert main(["inspect", str(job)]) == 1
    assert "shard-000001.mcap: missing" in capsys.readouterr().err
