"""The HTTP API end to end against a real `tcgen serve` (uvicorn on a loopback port) with the
real generator at 160x120: create, poll, list, download and read back; every invalid request
refused with its documented status naming the field; no path outside the manifest served."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from service_helpers import Server, running
from tcgen.config import GeneratorConfig
from tcgen.generate import generate_sample
from tcgen.shards import ShardReader, open_shards

CONFIG = GeneratorConfig(resolution=(160, 120))


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with running(tmp_path_factory.mktemp("api") / "data") as s:
        yield s


@pytest.fixture(scope="module")
def done_job(server: Server) -> dict[str, Any]:
    """A finished job of 5 samples in shards of 2 (the last one short)."""
    job_id = server.submit(5, shard_size=2, seed=3)
    return server.wait_state(job_id, "succeeded", "failed", timeout=120)


def test_create_poll_list_download_read_back(
    server: Server, done_job: dict[str, Any], tmp_path: Path
) -> None:
    assert done_job["state"] == "succeeded", done_job
    job_id = done_job["id"]
    assert done_job["progress"] == {"done": 5, "total": 5, "shards_done": 3, "shards_total": 3}
    assert done_job["error"] is None and done_job["config"]["resolution"] == [160, 120]

    listed = server.request("GET", "/v1/jobs").json()
    assert job_id in [j["id"] for j in listed]
    assert [j["id"] for j in server.request("GET", "/v1/jobs?state=succeeded").json()].count(
        job_id
    ) == 1

    shards = server.request("GET", f"/v1/jobs/{job_id}/shards").json()
    assert [(s["name"], s["scenes"], s["count"]) for s in shards] == [
        ("shard-000000.mcap", [0, 1], 2),
        ("shard-000001.mcap", [2, 3], 2),
        ("shard-000002.mcap", [4, 4], 1),
    ]
    for s in shards:
        r = server.request("GET", f"/v1/jobs/{job_id}/shards/{s['name']}")
        assert r.status == 200
        assert int(r.headers["content-length"]) == len(r.body) == s["bytes"]
        assert hashlib.sha256(r.body).hexdigest() == s["sha256"] == r.headers["x-sha256"]
        (tmp_path / s["name"]).write_bytes(r.body)
    with open_shards(sorted(tmp_path.glob("*.mcap"))) as got:
        assert [x.scene_index for x in got] == list(range(5))
        for k in range(5):
            assert got.get(k).equals(generate_sample(CONFIG, 3, k)), k
    with ShardReader(tmp_path / "shard-000000.mcap") as reader:
        assert reader.metadata["seed"] == 3


def test_download_is_ranged_and_has_head(server: Server, done_job: dict[str, Any]) -> None:
    path = f"/v1/jobs/{done_job['id']}/shards/shard-000001.mcap"
    whole = server.request("GET", path).body
    r = server.request("GET", path, headers={"Range": "bytes=8-99"})
    assert r.status == 206 and r.body == whole[8:100]
    assert r.headers["content-range"] == f"bytes 8-99/{len(whole)}"
    head = server.request("HEAD", path)
    assert head.status == 200 and head.body == b""
    assert int(head.headers["content-length"]) == len(whole)


def test_health_metrics_docs(server: Server, done_job: dict[str, Any]) -> None:
    assert server.request("GET", "/healthz").json()["status"] == "ok"
    text = server.request("GET", "/metrics").body.decode()
    for needle in (
        'tcgen_jobs{state="succeeded"} 1',
        "tcgen_samples_generated_total 5",
        "tcgen_samples_per_second ",
        "tcgen_worker_restarts_total 0",
        "# TYPE tcgen_samples_generated_total counter",
    ):
        assert needle in text, text
    assert server.request("GET", "/docs").status == 200
    paths = server.request("GET", "/openapi.json").json()["paths"]
    assert {
        "/v1/jobs",
        "/v1/jobs/{job_id}",
        "/v1/jobs/{job_id}/cancel",
        "/v1/jobs/{job_id}/shards",
        "/v1/jobs/{job_id}/shards/{name}",
        "/healthz",
        "/metrics",
    } <= set(paths)


def test_unknown_job_and_finished_cancel(server: Server, done_job: dict[str, Any]) -> None:
    for path in ("/v1/jobs/0123456789ab", "/v1/jobs/nope", "/v1/jobs/0123456789ab/shards"):
        r = server.request("GET", path)
        assert r.status == 404 and r.json()["field"] == "id", path
    r = server.request("POST", "/v1/jobs/0123456789ab/cancel")
    assert r.status == 404
    r = server.request("POST", f"/v1/jobs/{done_job['id']}/cancel")
    assert r.status == 409 and "succeeded" in r.json()["detail"]


BAD_REQUESTS: list[tuple[Any, int, str]] = [
    ({"n": 0}, 422, "n"),
    ({"n": -3}, 422, "n"),
    ({"n": 10_000_001}, 422, "n"),
    ({"n": "5"}, 422, "n"),
    ({"n": 2.5}, 422, "n"),
    ({"n": True}, 422, "n"),
    ({}, 422, "n"),
    ({"n": 5, "shard_size": 0}, 422, "shard_size"),
    ({"n": 5, "shard_size": 10_001}, 422, "shard_size"),
    ({"n": 5, "seed": -1}, 422, "seed"),
    ({"n": 5, "seed": 2**63}, 422, "seed"),
    ({"n": 5, "seed": 2**53}, 422, "seed"),
    ({"n": 5, "shards": 3}, 422, "shards"),
    ({"n": 5, "config": {"colour": "red"}}, 422, "config.colour"),
    ({"n": 5, "config": {"resolution": "10x10"}}, 422, "config.resolution"),
    ({"n": 5, "config": {"resolution": "5000x480"}}, 422, "config.resolution"),
    ({"n": 5, "config": {"resolution": "wide"}}, 422, "config.resolution"),
    ({"n": 5, "config": {"parts": "7-9"}}, 422, "config.parts"),
    ({"n": 5, "config": {"parts": "5-3"}}, 422, "config.parts"),
    ({"n": 5, "config": {"parts": "many"}}, 422, "config.parts"),
    ({"n": 5, "config": {"camera": "webcam"}}, 422, "config.camera"),
    ({"n": 5, "config": {"noise": "pink"}}, 422, "config.noise"),
    ({"n": 5, "config": {"margin": "wide"}}, 422, "config.margin"),
    ({"n": 5, "config": {"max_distance": 0.3}}, 422, "config.max_distance"),
    ({"n": 5, "config": {"camera": "kinect_v2", "max_distance": 0.45}}, 422, "config.max_distance"),
    ({"n": 5, "config": {"frame_slack": 0.9}}, 422, "config.frame_slack"),
    ({"n": 5, "config": {"scatter": 1.0}}, 422, "config.scatter"),
    ({"n": 5, "config": {"symmetry_iou": 1.0}}, 422, "config.symmetry_iou"),
    ({"n": 5, "config": {"meshes": "../../etc"}}, 422, "config.meshes"),
    ({"n": 5, "config": {"meshes": "/etc"}}, 422, "config.meshes"),
    ({"n": 5, "config": {"meshes": "absent"}}, 422, "config.meshes"),
    ({"n": 5, "config": "160x120"}, 422, "config"),
    ([5], 422, "body"),
    (b"{not json", 400, "body"),
    (b"", 422, "body"),
]


@pytest.mark.parametrize(("body", "status", "field"), BAD_REQUESTS)
def test_invalid_requests_name_the_field(
    server: Server, body: Any, status: int, field: str
) -> None:
    before = len(server.request("GET", "/v1/jobs").json())
    if isinstance(body, bytes):
        r = server.request("POST", "/v1/jobs", raw=body)
    else:
        r = server.request("POST", "/v1/jobs", body)
    assert r.status == status, r.body
    err = r.json()
    assert err["field"] == field, err
    assert field.split(".")[-1] in err["detail"] or field == "body", err
    assert len(server.request("GET", "/v1/jobs").json()) == before  # nothing was queued


def test_bad_query_names_the_field(server: Server) -> None:
    r = server.request("GET", "/v1/jobs?state=sleeping")
    assert r.status == 422 and r.json()["field"] == "state"


TRAVERSALS = [
    "shards/../manifest.json",
    "shards/..%2Fmanifest.json",
    "shards/%2e%2e%2fmanifest.json",
    "shards/%2e%2e%2f%2e%2e%2ftcgen.db",
    "shards/%252e%252e%252fmanifest.json",
    "shards/..%5Cmanifest.json",
    "shards/%2Fetc%2Fpasswd",
    "shards//etc/passwd",
    "shards/manifest.json",
    "shards/.tcgen.lock",
    "shards/..",
    "shards/%2e%2e",
    "shards/shard-000000.mcap%00",
    "../../tcgen.db",
    "..%2F..%2Ftcgen.db",
]


@pytest.mark.parametrize("tail", TRAVERSALS)
def test_download_serves_only_listed_shards(
    server: Server, done_job: dict[str, Any], tail: str
) -> None:
    r = server.request("GET", f"/v1/jobs/{done_job['id']}/{tail}")
    assert r.status in (400, 404), (r.status, r.body[:200])
    assert len(r.body) < 300 and "detail" in json.loads(r.body)
    for secret in (b"tcgen.job", b"SQLite format", b"root:", b"MCAP"):
        assert secret not in r.body
    r = server.request("GET", f"/v1/jobs/..%2F{done_job['id']}/shards/shard-000000.mcap")
    assert r.status in (400, 404)


def test_largest_job_is_accepted_and_cancels(server: Server) -> None:
    big = {"n": 10_000_000, "shard_size": 10_000, "seed": 2**53 - 1}
    r = server.request("POST", "/v1/jobs", big)
    assert r.status == 201 and r.json()["state"] == "queued"
    assert r.headers["location"] == f"/v1/jobs/{r.json()['id']}"
    got = server.request("POST", f"/v1/jobs/{r.json()['id']}/cancel").json()
    assert got["cancel_requested"] is True
    final = server.wait_state(got["id"], "cancelled", timeout=30)
    assert final["progress"]["total"] == 10_000_000 and final["progress"]["shards_total"] == 1000
