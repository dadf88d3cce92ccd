"""Hostile requests against a real server: a body over 1 MB (413, not echoed), huge values
(echoed at most 200 characters), non-integers where the docs promise integers, the bearer
scheme in any case, and Host names of other sites (DNS rebinding) on a loopback bind."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from service_helpers import HOST, Server, running
from tcgen.cli import main
from tcgen.service.guards import MAX_BODY_BYTES, host_name

TOKEN = "s3cret-t0ken"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    d = tmp_path_factory.mktemp("guards")
    (d / "token").write_text(TOKEN)
    with running(d / "data", "--token-file", str(d / "token"), "--allowed-host", "My.Box",
                 token=TOKEN) as s:  # fmt: skip
        yield s


def post_raw(server: Server, head: dict[str, str], body: bytes = b"") -> tuple[int, bytes]:
    """POST /v1/jobs with these headers and exactly these body bytes on a raw socket; the
    status and body of the answer. (A client that went on sending 10 MB after the server
    answered would see its connection reset: a 413 comes as soon as the limit is passed.)"""
    head = {"Host": f"{HOST}:{server.port}", "Authorization": f"Bearer {TOKEN}", **head}
    lines = "".join(f"{k}: {v}\r\n" for k, v in head.items())
    with socket.create_connection((HOST, server.port), timeout=30) as sock:
        sock.sendall(f"POST /v1/jobs HTTP/1.1\r\n{lines}\r\n".encode() + body)
        reply = b""
        while chunk := sock.recv(65536):
            reply += chunk
    status = int(reply.split(b" ", 2)[1])
    return status, reply.split(b"\r\n\r\n", 1)[1]


def test_a_body_over_1_mb_is_413_and_not_echoed(server: Server) -> None:
    # a Content-Length over the limit (10 MB): refused before a byte of the body is read
    status, answer = post_raw(server, {"Content-Length": str(10 << 20)})
    assert status == 413 and len(answer) < 200
    assert json.loads(answer) == {
        "detail": f"the request body is over the {MAX_BODY_BYTES} byte limit",
        "field": "body",
    }
    # chunked, no Content-Length: refused once the bytes read pass the limit
    piece = b"y" * (64 << 10)
    pieces = MAX_BODY_BYTES // len(piece) + 1
    body = b"".join(b"%x\r\n%s\r\n" % (len(piece), piece) for _ in range(pieces))
    status, answer = post_raw(server, {"Transfer-Encoding": "chunked"}, body + b"0\r\n\r\n")
    assert status == 413 and b"byte limit" in answer and len(answer) < 200
    # at the limit it is read (and refused for what it says, not for its size)
    at_limit = b'{"n": "' + b"z" * (MAX_BODY_BYTES - 10) + b'"}'
    assert len(at_limit) <= MAX_BODY_BYTES
    assert server.request("POST", "/v1/jobs", raw=at_limit).status == 422
    assert server.request("GET", "/v1/jobs").json() == []  # nothing was created


def test_errors_echo_at_most_200_characters(server: Server) -> None:
    huge = "x" * (MAX_BODY_BYTES // 2)
    cases = [
        ({"n": huge}, "n"),
        ({"n": 1, "config": {"camera": huge}}, "config.camera"),
        ({"n": 1, "config": {"resolution": huge}}, "config.resolution"),
        ({"n": 1, "config": {huge: 1}}, None),
        ({"n": 1, huge: 1}, None),
        ({"n": 1, "config": {"meshes": huge}}, "config.meshes"),  # was a 500 (ENAMETOOLONG)
        ({"n": [1] * 100_000}, "n"),
    ]
    for body, field in cases:
        r = server.request("POST", "/v1/jobs", body)
        assert r.status == 422, r.body[:300]
        assert len(r.body) < 600, (field, len(r.body))
        if field:
            assert r.json()["field"] == field
        assert len(r.json()["field"]) <= 200 + len("config.")
        if field in ("n", "config.camera", "config.resolution"):  # the value, cut, its length said
            assert " characters)" in r.json()["detail"], r.json()["detail"]
    r = server.request("GET", "/v1/jobs/" + "a" * 5000)
    assert r.status == 404 and len(r.body) < 400
    r = server.request("GET", "/v1/jobs?state=" + "b" * 5000)
    assert r.status == 422 and len(r.body) < 600


@pytest.mark.parametrize(
    ("config", "field"),
    [
        ({"parts": [3.5, 4]}, "config.parts"),
        ({"parts": [3, "4"]}, "config.parts"),
        ({"parts": [True, 4]}, "config.parts"),
        ({"resolution": ["320", "240"]}, "config.resolution"),
        ({"resolution": [320.5, 240]}, "config.resolution"),
    ],
)
def test_config_integers_must_be_json_integers(server: Server, config: dict, field: str) -> None:
    r = server.request("POST", "/v1/jobs", {"n": 1, "config": config})
    assert r.status == 422, r.body
    assert r.json()["field"] == field and "is not two integers" in r.json()["detail"]


def test_integral_numbers_are_integers(server: Server) -> None:
    """JSON has one number type and JSON Schema's "integer" takes 4.0: so does the API, as the
    OpenAPI document says, with nothing truncated."""
    r = server.request(
        "POST",
        "/v1/jobs",
        {"n": 2.0, "seed": 7.0, "config": {"parts": [3, 4.0], "resolution": [320.0, 240]}},
    )
    assert r.status == 201, r.body
    job = server.job(r.json()["id"])
    assert (job["n"], job["seed"], job["config"]["parts"], job["config"]["resolution"]) == (
        2,
        7,
        [3, 4],
        [320, 240],
    )
    assert server.request("POST", f"/v1/jobs/{job['id']}/cancel").status == 200


def test_the_bearer_scheme_is_case_insensitive(server: Server) -> None:
    for scheme in ("Bearer", "bearer", "BEARER", "bEaReR"):
        auth = {"Authorization": f"{scheme} {TOKEN}"}
        assert server.request("GET", "/v1/jobs", headers=auth).status == 200, scheme
    for bad in (f"Basic {TOKEN}", f"Bearer{TOKEN}", f"bearer {TOKEN}x", "bearer"):
        assert server.request("GET", "/v1/jobs", headers={"Authorization": bad}).status == 401


def test_only_this_machines_names_are_answered(server: Server) -> None:
    port = server.port
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", "localhost", f"my.box:{port}",
                 f"MY.BOX:{port}", f"[::1]:{port}"):  # fmt: skip
        assert server.request("GET", "/healthz", headers={"Host": host}).status == 200, host
    for host in (f"evil.example:{port}", "rebind.attacker.test", f"my.box.evil:{port}", "x" * 300):
        for path in ("/healthz", "/v1/jobs", "/openapi.json"):
            r = server.request("GET", path, headers={"Host": host})
            assert r.status == 400, (host, path)
            assert r.json()["field"] == "Host" and "--allowed-host" in r.json()["detail"]
            assert len(r.body) < 500


def test_host_name_parsing() -> None:
    assert host_name(b"a.b:8000") == "a.b" and host_name(b"A.B") == "a.b"
    assert host_name(b"[::1]:80") == "::1" and host_name(b"::1") == "::1"


def test_serve_refuses_a_bad_allowed_host(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    argv = ["serve", "--data", str(tmp_path / "d"), "--allowed-host", "http://x:80"]
    assert main(argv) == 2
    assert "--allowed-host" in capsys.readouterr().err
