"""`tcgen shard` and `tcgen inspect` end to end with the real generator at a small size:
round trip, determinism across workers and shard sizes, SIGKILL and resume, broken shards
named by inspect, and bad arguments refused with status 2 and nothing written."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader
from tcgen.cli import main
from tcgen.config import GeneratorConfig
from tcgen.shards import Manifest, ShardError, ShardReader, open_shards

RES = "160x120"
CONFIG = GeneratorConfig(resolution=(160, 120))


def tcgen(*args: str, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tcgen.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        **kw,
    )  # type: ignore[call-overload]


def shard(out: Path, n: int, *extra: str) -> subprocess.CompletedProcess[str]:
    r = tcgen("shard", "--n", str(n), "--out", str(out), "--resolution", RES, "--quiet", *extra)
    assert r.returncode == 0, r.stderr
    return r


def message_bytes(job: Path) -> dict[int, list[tuple[str, bytes]]]:
    """Every message of every sample, per scene index, through the plain mcap reader."""
    out: dict[int, list[tuple[str, bytes]]] = defaultdict(list)
    for p in sorted(job.glob("*.mcap")):
        with open(p, "rb") as f:
            for _, ch, msg in make_reader(f).iter_messages():
                out[msg.log_time].append((ch.topic, msg.data))
    return dict(out)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    job = tmp_path_factory.mktemp("ref") / "job"
    shard(job, 6, "--workers", "1", "--shard-size", "3", "--seed", "5")
    return job


def test_generate_write_read_back(reference: Path) -> None:
    from tcgen.generate import generate_sample

    with open_shards(reference) as s:
        assert len(s) == 6
        for k, got in enumerate(s):
            assert got.equals(generate_sample(CONFIG, 5, k)), k
    r = tcgen("inspect", str(reference))
    assert r.returncode == 0, r.stderr
    assert "6 samples in 2 shards" in r.stdout and "complete" in r.stdout and "OK" in r.stdout


@pytest.mark.parametrize(
    "extra", [("--workers", "2", "--shard-size", "3"), ("--workers", "2", "--shard-size", "5")]
)
def test_deterministic_across_workers_and_shard_sizes(
    reference: Path, tmp_path: Path, extra: tuple[str, ...]
) -> None:
    shard(tmp_path / "job", 6, "--seed", "5", *extra)
    assert message_bytes(tmp_path / "job") == message_bytes(reference)


def test_sigkill_then_resume(tmp_path: Path) -> None:
    job, n = tmp_path / "job", 12
    args = [
        sys.executable,
        "-m",
        "tcgen.cli",
        "shard",
        "--n",
        str(n),
        "--out",
        str(job),
        "--resolution",
        RES,
        "--shard-size",
        "2",
        "--workers",
        "2",
        "--quiet",
    ]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        m = Manifest.load(job) if (job / "manifest.json").exists() else None
        if m is not None and m.shards:
            break
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed = Manifest.load(job)
    assert killed is not None and not killed.complete, "the job finished before it was killed"
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    with open_shards(job) as s:
        assert [x.scene_index for x in s] == list(range(n))
    assert not list(job.glob(".*.tmp"))
    assert tcgen("inspect", str(job)).returncode == 0


def test_inspect_and_reader_name_broken_shards(reference: Path, tmp_path: Path) -> None:
    job = tmp_path / "job"
    job.mkdir()
    for p in reference.iterdir():
        (job / p.name).write_bytes(p.read_bytes())
    a, b = job / "shard-000000.mcap", job / "shard-000001.mcap"
    a.write_bytes(a.read_bytes()[:-4])
    data = bytearray(b.read_bytes())
    data[len(data) // 2] ^= 0x40
    b.write_bytes(bytes(data))
    r = tcgen("inspect", str(job))
    assert r.returncode == 1
    assert "shard-000000.mcap" in r.stderr and "shard-000001.mcap" in r.stderr
    r = tcgen("inspect", str(job / "*.mcap"))  # without the manifest's sha256 too
    assert r.returncode == 1
    assert "shard-000000.mcap" in r.stderr and "shard-000001.mcap" in r.stderr
    with pytest.raises(ShardError, match="shard-000000"):
        ShardReader(a)
    with pytest.raises(ShardError, match="shard-000001"), ShardReader(b) as reader:
        list(reader)


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--n", "0"], "--n"),
        (["--n", "-5"], "--n"),
        (["--n", "4", "--parts", "7-9"], "--parts"),
        (["--n", "4", "--resolution", "0x0"], "--resolution"),
        (["--n", "4", "--workers", "0"], "--workers"),
        (["--n", "4", "--shard-size", "0"], "--shard-size"),
        (["--n", "4", "--max-distance", "0.3"], "--max-distance"),
        (["--n", "4", "--frame-slack", "0.5"], "--frame-slack"),
        (["--n", "4", "--scatter", "2"], "--scatter"),
        (["--n", "4", "--symmetry-iou", "1.5"], "--symmetry-iou"),
    ],
)
def test_bad_arguments_exit_2_and_touch_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], needle: str
) -> None:
    out = tmp_path / "job"
    assert main(["shard", "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err
    assert needle in err and "error" in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_unwritable_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    assert main(["shard", "--n", "2", "--out", str(tmp_path / "file" / "job")]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert main(["shard", "--n", "2", "--out", str(tmp_path / "file")]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


def test_refuses_to_mix_jobs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "job"
    fake = ["--sample-fn", "tcgen.shards.fake:fake_sample", "--quiet", "--resolution", RES]
    assert main(["shard", "--n", "3", "--out", str(out), "--workers", "1", *fake]) == 0
    before = (out / "manifest.json").read_text()
    assert main(["shard", "--n", "3", "--out", str(out), "--seed", "1", *fake]) == 2
    err = capsys.readouterr().err
    assert "seed" in err and "different job" in err
    assert main(["shard", "--n", "3", "--out", str(out), "--noise", "none", *fake]) == 2
    assert "config" in capsys.readouterr().err
    assert (out / "manifest.json").read_text() == before


def test_broken_manifest_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "job"
    out.mkdir()
    (out / "manifest.json").write_text("{not json")
    assert main(["shard", "--n", "2", "--out", str(out), "--quiet"]) == 2
    assert "manifest.json" in capsys.readouterr().err
    assert main(["inspect", str(out)]) == 1
    assert "manifest.json" in capsys.readouterr().err
