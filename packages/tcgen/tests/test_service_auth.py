"""The bearer token (401 without it, 200 with it, /healthz always open) against a real server,
and `tcgen serve` refusing, with status 2 and before listening, what it must not do."""

from __future__ import annotations

from pathlib import Path

import pytest
from service_helpers import running
from tcgen.cli import main
from tcgen.client import APIError, Client
from tcgen.service.auth import check_listen, is_loopback
from tcgen.service.server import lock_data_dir

TOKEN = "s3cret-t0ken"


def test_token_required_everywhere_but_healthz(tmp_path: Path) -> None:
    (tmp_path / "token").write_text(TOKEN + "\n")
    with running(tmp_path / "data", "--token-file", str(tmp_path / "token")) as s:
        assert s.request("GET", "/healthz").status == 200
        for method, path in [
            ("GET", "/v1/jobs"),
            ("POST", "/v1/jobs"),
            ("GET", "/v1/jobs/0123456789ab"),
            ("GET", "/v1/jobs/0123456789ab/shards/shard-000000.mcap"),
            ("GET", "/metrics"),
            ("GET", "/docs"),
            ("GET", "/openapi.json"),
            ("GET", "/no/such/path"),
        ]:
            for bad in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}):
                r = s.request(method, path, headers=bad, raw=b"{}" if method == "POST" else None)
                assert r.status == 401, (method, path, bad, r.status)
                assert r.json()["field"] == "Authorization"
                assert r.headers["www-authenticate"].startswith("Bearer")
        good = {"Authorization": f"Bearer {TOKEN}"}
        assert s.request("GET", "/v1/jobs", headers=good).json() == []  # the POSTs made nothing
        for path in ("/v1/jobs", "/metrics", "/openapi.json", "/docs"):
            assert s.request("GET", path, headers=good).status == 200, path
        with pytest.raises(APIError) as e:
            Client(s.url).jobs()
        assert e.value.status == 401
        assert Client(s.url, token=TOKEN).jobs() == []


def test_listen_rules() -> None:
    for host in ("127.0.0.1", "127.3.4.5", "::1", "[::1]", "localhost"):
        assert is_loopback(host), host
        check_listen(host, None, False)
    for host in ("0.0.0.0", "::", "10.0.0.1", "example.org"):
        assert not is_loopback(host), host
        with pytest.raises(ValueError, match="token"):
            check_listen(host, None, False)
        check_listen(host, "t", False)
        check_listen(host, None, True)


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--host", "0.0.0.0"], "--token-file"),
        (["--port", "0"], "--port"),
        (["--port", "70000"], "--port"),
        (["--workers", "0"], "--workers"),
        (["--backend", "dask"], "--backend"),
        (["--ray-address", "127.0.0.1:6379"], "--ray-address"),
        (["--token-file", "/nonexistent/token"], "--token-file"),
    ],
)
def test_serve_refuses_bad_arguments(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], needle: str
) -> None:
    assert main(["serve", "--data", str(tmp_path / "data"), *flags]) == 2
    err = capsys.readouterr().err
    assert needle in err and "error" in err
    assert not (tmp_path / "data").exists()


def test_serve_refuses_empty_token_and_busy_data_dir(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "token").write_text("\n")
    token = str(tmp_path / "token")
    assert main(["serve", "--data", str(tmp_path / "data"), "--token-file", token]) == 2
    assert "--token-file" in capsys.readouterr().err
    lock = lock_data_dir(tmp_path / "busy")
    try:
        assert main(["serve", "--data", str(tmp_path / "busy")]) == 2
        assert "in use by another tcgen serve" in capsys.readouterr().err
    finally:
        lock.close()
