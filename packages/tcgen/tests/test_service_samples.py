"""The sample routes against a real `tcgen serve` with a token: a preview is exactly what
`tcgen.preview` draws of the shard's sample, the labels are the shard's; samples of unfinished
shards and past n are 404 naming the index; and every route of the API, new ones included,
answers 401 without the token while the page's shell (which holds no data) loads."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import pytest
from service_helpers import DELAY_VAR, Server, running
from tcgen.preview import draw_sample
from tcgen.shards import open_shards

TOKEN = "t0ken-for-samples"
SLOW_FAKE = ("--sample-fn", "service_helpers:slow_fake")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """One worker and 0.4 s a sample: a shard of 2 takes 0.8 s, long enough to look between."""
    tmp = tmp_path_factory.mktemp("samples")
    (tmp / "token").write_text(TOKEN)
    with running(
        tmp / "data", *SLOW_FAKE, "--token-file", str(tmp / "token"), workers=1,
        env={DELAY_VAR: "0.4"}, token=TOKEN,
    ) as s:  # fmt: skip
        yield s


@pytest.fixture(scope="module")
def done_job(server: Server) -> dict[str, Any]:
    job_id = server.submit(3, shard_size=2, seed=5)
    return server.wait_state(job_id, "succeeded", "failed", timeout=60)


def test_preview_is_tcgen_preview_of_the_shard_sample(
    server: Server, done_job: dict[str, Any]
) -> None:
    assert done_job["state"] == "succeeded", done_job
    job_id = done_job["id"]
    with open_shards(server.data / "jobs" / job_id) as shards:
        for k in range(3):
            r = server.request("GET", f"/v1/jobs/{job_id}/samples/{k}/preview.png")
            assert r.status == 200 and r.headers["content-type"] == "image/png"
            got = cv2.imdecode(np.frombuffer(r.body, np.uint8), cv2.IMREAD_COLOR)
            sample = shards.get(k)
            assert np.array_equal(got, draw_sample(sample)), k
            again = server.request("GET", f"/v1/jobs/{job_id}/samples/{k}/preview.png")
            assert again.body == r.body  # the cached one is the same picture

            labels = server.request("GET", f"/v1/jobs/{job_id}/samples/{k}").json()
            assert labels == {
                "shard": "shard-000000.mcap" if k < 2 else "shard-000001.mcap",
                "labels": sample.labels(),
            }


def test_missing_samples_are_404_naming_the_index(server: Server) -> None:
    job_id = server.submit(4, shard_size=2, seed=6)
    server.wait_until(job_id, lambda s: s["progress"]["shards_done"] >= 1, timeout=60)
    assert server.request("GET", f"/v1/jobs/{job_id}/samples/1/preview.png").status == 200
    r = server.request("GET", f"/v1/jobs/{job_id}/samples/3/preview.png")
    assert (r.status, r.json()["field"]) == (404, "index"), r.body
    assert "not in a finished shard yet" in r.json()["detail"]
    server.wait_state(job_id, "succeeded", timeout=60)
    for path, status, needle in [
        (f"/v1/jobs/{job_id}/samples/4/preview.png", 404, "samples 0..3, not 4"),
        (f"/v1/jobs/{job_id}/samples/-1", 404, "samples 0..3, not -1"),
        (f"/v1/jobs/{job_id}/samples/x/preview.png", 422, "index"),
        ("/v1/jobs/0123456789ab/samples/0/preview.png", 404, "no job"),
    ]:
        r = server.request("GET", path)
        assert r.status == status and needle in r.json()["detail"], (path, r.body)


def test_every_route_needs_the_token_but_the_page_shell(
    server: Server, done_job: dict[str, Any]
) -> None:
    spec = server.request("GET", "/openapi.json").json()
    assert "/v1/jobs/{job_id}/samples/{index}/preview.png" in spec["paths"]
    values = {"job_id": done_job["id"], "index": "0", "name": "shard-000000.mcap"}
    checked = 0
    for template, methods in spec["paths"].items():
        path = re.sub(r"\{(\w+)\}", lambda m: values[m.group(1)], template)
        for method in methods:
            r = server.request(method.upper(), path, token="wrong", raw=b"{}")
            bare = server.request(method.upper(), path, headers={"Authorization": ""})
            want = 200 if path == "/healthz" else 401
            assert r.status == bare.status == want, (method, path, r.status, bare.status)
            checked += 1
    assert checked >= 10
    for path in ("/", f"/jobs/{done_job['id']}", "/static/app.js", "/static/style.css"):
        r = server.request("GET", path, headers={"Authorization": ""})
        assert r.status == 200, path
        assert done_job["id"].encode() not in r.body  # the shell holds no data
    shell = server.request("GET", "/", headers={"Authorization": ""})
    assert "script-src 'self'" in shell.headers["content-security-policy"]
    for path in ("/static/../app.py", "/static/index.html", "/jobs/zzz", "/static/", "/jobs/"):
        r = server.request("GET", path, headers={"Authorization": ""})
        assert r.status == 401, path
