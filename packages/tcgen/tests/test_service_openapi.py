"""The OpenAPI document describes the API: schemathesis, run against a real `tcgen serve`
from its own /openapi.json, positive and negative (schema-valid requests must be accepted,
invalid ones refused, every status and body must be the documented ones), finds nothing.

Jobs it creates run a sample function that sleeps, so the run measures the API, not the
generator; the example count is bounded and the seed fixed, so it takes seconds."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from service_helpers import DELAY_VAR, running

EXAMPLES = 25
SEED = 1


def test_schemathesis_finds_nothing(tmp_path: Path) -> None:
    fake = ("--sample-fn", "service_helpers:slow_fake")
    with running(tmp_path / "data", *fake, workers=1, env={DELAY_VAR: "3600"}) as server:
        run = subprocess.run(
            [sys.executable, "-m", "schemathesis.cli", "run", f"{server.url}/openapi.json",
             "--mode", "all", "--max-examples", str(EXAMPLES), "--seed", str(SEED),
             "--no-color", "--report-dir", str(tmp_path / "reports")],
            capture_output=True, text=True, timeout=240, cwd=tmp_path,
        )  # fmt: skip
        log = server.tail(200_000)
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]
    summary = run.stdout.split("SUMMARY")[-1]
    selected = re.search(r"Selected: (\d+)/(\d+)\s+Tested: (\d+)", summary)
    assert selected and len(set(selected.groups())) == 1, summary  # every operation tried
    cases = re.search(r"(\d+) generated, (\d+) passed", summary)
    assert cases and cases[1] == cases[2] and int(cases[1]) > 200, summary
    assert "Traceback" not in log and " 500 " not in log


def test_the_token_is_in_the_document(tmp_path: Path) -> None:
    """With --token-file, the document says every path but /healthz needs the bearer token."""
    (tmp_path / "token").write_text("t0ken")
    with running(tmp_path / "data", "--token-file", str(tmp_path / "token"), token="t0ken") as s:
        doc = s.request("GET", "/openapi.json").json()
    assert doc["components"]["securitySchemes"] == {"bearer": {"type": "http", "scheme": "bearer"}}
    assert doc["security"] == [{"bearer": []}]
    assert doc["paths"]["/healthz"]["get"]["security"] == []
    assert "401" in doc["paths"]["/v1/jobs"]["post"]["responses"]
    for path in ("/metrics", "/v1/jobs/{job_id}/shards/{name}"):  # not JSON when they succeed
        for response in (r for op in doc["paths"][path].values() for r in op["responses"].values()):
            if "ErrorOut" in str(response):
                assert list(response["content"]) == ["application/json"], (path, response)
    config = doc["components"]["schemas"]["JobRequest"]["properties"]["config"]
    assert config["additionalProperties"] is False and "parts" in config["properties"]
