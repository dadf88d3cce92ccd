"""`tcgen.client` and `tcgen jobs submit|status|wait|download|cancel` against a real server
with the real generator: a downloaded job directory is whole (sha256-checked shards and a
manifest `tcgen inspect` accepts), a second download resumes, errors carry the field."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from service_helpers import RES, Server, free_port, running
from tcgen.cli import main
from tcgen.client import APIError, Client
from tcgen.config import GeneratorConfig
from tcgen.generate import generate_sample
from tcgen.shards import Manifest, open_shards
from tcgen.shards.validate import inspect

CONFIG = GeneratorConfig(resolution=(160, 120))


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with running(tmp_path_factory.mktemp("client") / "data") as s:
        yield s


def test_submit_wait_download(server: Server, tmp_path: Path) -> None:
    c = Client(server.url)
    assert c.health()["status"] == "ok"
    job = c.submit(4, shard_size=2, seed=9, config={"resolution": RES})
    assert job["state"] == "queued"
    seen: list[dict[str, Any]] = []
    final = c.wait(job["id"], poll=0.1, timeout=120, progress=seen.append)
    assert final["state"] == "succeeded" and seen[-1] == final
    assert [e["name"] for e in c.shards(job["id"])] == ["shard-000000.mcap", "shard-000001.mcap"]

    out = tmp_path / "job"
    m = c.download(job["id"], out)
    assert m.complete and m.seed == 9 and Manifest.load(out) == m
    assert inspect(str(out)).ok
    with open_shards(out) as s:
        assert [x.scene_index for x in s] == list(range(4))
        assert s.get(3).equals(generate_sample(CONFIG, 9, 3))

    first = out / "shard-000000.mcap"
    mtime = first.stat().st_mtime_ns
    second = out / "shard-000001.mcap"
    second.write_bytes(second.read_bytes()[:-10])  # a broken local copy is fetched again
    c.download(job["id"], out)
    assert first.stat().st_mtime_ns == mtime  # the good one was kept
    assert inspect(str(out)).ok
    assert not list(out.glob(".*.tmp"))
    assert "tcgen_samples_generated_total" in c.metrics()


def test_errors_carry_status_and_field(server: Server) -> None:
    c = Client(server.url)
    with pytest.raises(APIError) as e:
        c.submit(4, config={"parts": "7-9"})
    assert e.value.status == 422 and e.value.field == "config.parts"
    with pytest.raises(APIError) as e:
        c.status("0123456789ab")
    assert e.value.status == 404 and e.value.field == "id"
    with pytest.raises(APIError) as e:
        Client(f"http://127.0.0.1:{_closed_port()}", timeout=2).jobs()
    assert e.value.status == 0 and "cannot reach" in str(e.value)


def _closed_port() -> int:
    return free_port()  # nothing listens there once the probe socket is closed


def test_jobs_commands(
    server: Server,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("TCGEN_URL", server.url)
    argv = ["jobs", "submit", "--n", "3", "--shard-size", "2", "--resolution", RES, "--wait"]
    assert main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    job_id = out[0]
    assert len(job_id) == 12 and "succeeded" in out[-1] and "3/3 samples" in out[-1]

    assert main(["jobs", "status", job_id]) == 0
    assert "succeeded" in capsys.readouterr().out
    assert main(["jobs", "status"]) == 0
    assert job_id in capsys.readouterr().out
    assert main(["jobs", "wait", job_id, "--quiet"]) == 0
    capsys.readouterr()
    assert main(["jobs", "download", job_id, "--out", str(tmp_path / "dl")]) == 0
    assert "2 shards" in capsys.readouterr().out and inspect(str(tmp_path / "dl")).ok

    assert main(["jobs", "cancel", job_id]) == 2  # already succeeded: the server's 409
    assert "409" in capsys.readouterr().err
    assert main(["jobs", "status", "0123456789ab"]) == 2
    assert "404" in capsys.readouterr().err
    assert main(["jobs", "submit", "--n", "3", "--parts", "7-9"]) == 2  # refused locally
    assert "--parts" in capsys.readouterr().err
    assert main(["jobs", "submit", "--n", "3", "--resolution", "wide"]) == 2  # as tcgen shard
    assert "--resolution" in capsys.readouterr().err
    assert main(["jobs", "submit", "--n", "3", "--seed", "-1"]) == 2
    assert "--seed: must be between 0" in capsys.readouterr().err
    assert main(["jobs", "status", "--url", f"http://127.0.0.1:{_closed_port()}"]) == 1
    assert "cannot reach" in capsys.readouterr().err
