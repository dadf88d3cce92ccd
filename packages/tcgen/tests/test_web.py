"""The web page in a real browser (headless Chromium driven by Playwright) against a real
`tcgen serve` with a token and the real generator: submit from the form and watch the job
succeed without reloading, open a preview, download a shard and check its sha256, see the
API's error beside a bad field, cancel after confirming, see nothing without the token, and a
failed job's error (on a server without a token, where downloads are plain links)."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, BrowserContext, Page, expect, sync_playwright
from service_helpers import Server, running
from tcgen.shards import Manifest, open_shards

TOKEN = "br0wser-t0ken"
CHROMIUM = os.environ.get("TCGEN_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
WAIT_MS = 60_000
BIG_SEED = 2**53 + 1  # past what a JS number holds exactly: the form must send the digits


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"no Chromium at {CHROMIUM}: apt-get install chromium (.ci/run does)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True)
        yield b
        b.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    tmp = tmp_path_factory.mktemp("web")
    (tmp / "token").write_text(TOKEN)
    with running(tmp / "data", "--token-file", str(tmp / "token"), token=TOKEN) as s:
        yield s


@pytest.fixture
def context(browser: Browser) -> Iterator[BrowserContext]:
    """A fresh browser profile; an uncaught error in the page's script fails the test."""
    ctx = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True)
    ctx.set_default_timeout(WAIT_MS)
    errors: list[str] = []
    ctx.on("weberror", lambda e: errors.append(str(e.error)))
    yield ctx
    ctx.close()
    assert errors == []


def signed_in(context: BrowserContext, server: Server, path: str = "/") -> Page:
    """A page opened from a link that carries the token in its fragment."""
    page = context.new_page()
    page.goto(f"{server.url}{path}#token={TOKEN}")
    return page


def test_submit_watch_preview_download(
    context: BrowserContext, server: Server, tmp_path: Path
) -> None:
    page = signed_in(context, server)
    expect(page.locator("#submit-form")).to_be_visible()
    assert "#" not in page.url  # the fragment's token left the address bar...
    assert page.evaluate("sessionStorage.getItem('tcgen.token')") == TOKEN  # ...for the tab

    for name, value in [("n", "4"), ("shard_size", "2"), ("seed", str(BIG_SEED)),
                        ("resolution", "160x120"), ("parts", "3-4")]:  # fmt: skip
        page.fill(f"#f-{name}", value)
    page.select_option("#f-noise", "gaussian")
    page.click("#submit-form button[type=submit]")
    expect(page.locator("#submit-status")).to_contain_text("queued")
    job_id = page.locator("#submit-status").inner_text().split()[1]
    row = page.locator(f"#job-{job_id}")
    expect(row).to_be_visible()
    expect(row).to_have_attribute("data-state", "succeeded", timeout=WAIT_MS)  # live, no reload
    expect(row).to_contain_text("4 / 4")
    expect(row).to_contain_text("2 / 2 shards")
    job = server.job(job_id)
    assert (job["n"], job["seed"], job["config"]["noise"]) == (4, BIG_SEED, "gaussian")
    assert job["config"]["resolution"] == [160, 120] and job["config"]["parts"] == [3, 4]

    row.locator("a").click()
    page.wait_for_url(f"**/jobs/{job_id}")
    expect(page.locator("#config")).to_contain_text("[160,120]")
    expect(page.locator("#shards tbody tr")).to_have_count(2)
    expect(page.locator("#gallery figure")).to_have_count(4)

    job_dir = server.data / "jobs" / job_id
    with open_shards(job_dir) as shards:
        first = shards.get(0)
    card = page.locator("#sample-0")
    expect(card.locator(".tool-family")).to_have_text(f"{first.tool.family} ({first.tool.source})")
    target = first.target
    expect(card.locator(".target")).to_have_text(
        f"{target.parts[0]} + {target.parts[1]}, fitness {target.fitness:.2f}"
    )
    expect(card.locator(".parts")).to_contain_text(f"0: {first.parts[0].family}")
    card.locator("button.thumb").click()
    viewer = page.locator("#viewer img")
    expect(viewer).to_be_visible()
    size = viewer.evaluate("img => [img.naturalWidth, img.naturalHeight]")
    assert size == [640 * 2, 480 + 28]  # both scenes at 160x120, upscaled to 480 high, + footer
    page.keyboard.press("Escape")
    expect(page.locator("#viewer")).to_have_count(0)

    listed = {e.name: e.sha256 for e in Manifest.load(job_dir).shards}
    shard_row = page.locator("#shards tbody tr").first
    name = shard_row.get_attribute("data-name")
    with page.expect_download() as download:
        shard_row.locator("a.download").click()
    saved = tmp_path / "got.mcap"
    download.value.save_as(saved)
    assert download.value.suggested_filename == name
    assert hashlib.sha256(saved.read_bytes()).hexdigest() == listed[name]


def test_bad_fields_show_the_api_error(context: BrowserContext, server: Server) -> None:
    before = len(server.request("GET", "/v1/jobs").json())
    page = signed_in(context, server)
    cases = [
        ("shard_size", "20000", "shard_size: Input should be less than or equal to 10000"),
        ("parts", "2-9", "config.parts: 2-9 is not a range within 2-6"),
        ("resolution", "16x16", "config.resolution: 16x16 is outside 32..4096 pixels a side"),
        ("n", "abc", "n: Input should be a valid integer"),
        ("seed", "-1", "seed: Input should be greater than or equal to 0"),
    ]
    for name, bad, message in cases:
        good = page.input_value(f"#f-{name}")
        page.fill(f"#f-{name}", bad)
        page.click("#submit-form button[type=submit]")
        expect(page.locator(f"#e-{name}")).to_contain_text(message)
        expect(page.locator(f"#f-{name}")).to_have_attribute("aria-invalid", "true")
        for other in ("n", "shard_size", "seed", "resolution", "parts"):
            if other != name:
                expect(page.locator(f"#e-{other}")).to_have_text("")
        page.fill(f"#f-{name}", good)
    assert len(server.request("GET", "/v1/jobs").json()) == before


def test_cancel_asks_first(context: BrowserContext, server: Server) -> None:
    job_id = server.submit(2000, shard_size=1000)
    page = signed_in(context, server, f"/jobs/{job_id}")
    cancel = page.locator("#cancel")
    page.once("dialog", lambda d: d.dismiss())
    cancel.click()
    assert server.job(job_id)["cancel_requested"] is False
    page.once("dialog", lambda d: d.accept())
    cancel.click()
    expect(page.locator("#job")).to_have_attribute("data-state", "cancelled", timeout=WAIT_MS)
    expect(page.locator("#cancel")).to_have_count(0)


def test_nothing_without_the_token(context: BrowserContext, server: Server) -> None:
    job_id = server.submit(1, seed=11)
    server.wait_state(job_id, "succeeded")
    page = context.new_page()
    for path in ("/", f"/jobs/{job_id}"):
        page.goto(server.url + path)
        expect(page.locator("#token-form")).to_be_visible()
        assert job_id not in page.content()
        expect(page.locator("#jobs, #shards, #gallery, #submit-form")).to_have_count(0)
    for path in (f"/v1/jobs/{job_id}/samples/0/preview.png", f"/v1/jobs/{job_id}/shards",
                 f"/v1/jobs/{job_id}/shards/shard-000000.mcap"):  # fmt: skip
        assert page.request.get(server.url + path).status == 401, path

    page.fill("#token", "not-the-token")
    page.click("#token-form button")
    expect(page.locator("#token-form [role=alert]")).to_have_text("That token was refused.")
    assert job_id not in page.content()

    page.fill("#token", TOKEN)
    page.click("#token-form button")
    expect(page.locator("#shards tbody tr")).to_have_count(1)
    preview = page.locator("#sample-0 img.preview")
    expect(preview).to_have_attribute("src", re.compile("^blob:"))
    page.wait_for_function(
        "img => img.complete && img.naturalWidth > 0", arg=preview.element_handle()
    )


def test_a_failed_job_shows_its_error_and_no_token_needs_none(
    browser: Browser, tmp_path: Path
) -> None:
    """Without --token-file the page asks for nothing and a shard link is a plain download."""
    args = ("--sample-fn", "service_helpers:fails_on_2")
    with running(tmp_path / "data", *args, workers=1) as server:
        job_id = server.submit(3, shard_size=1)
        ctx = browser.new_context(accept_downloads=True)
        ctx.set_default_timeout(WAIT_MS)
        page = ctx.new_page()
        page.goto(server.url)
        row = page.locator(f"#job-{job_id}")
        expect(row).to_have_attribute("data-state", "failed")
        expect(row.locator(".job-error summary")).to_contain_text("no valid sample here")
        row.locator("a").click()
        expect(page.locator("#job-error")).to_contain_text("RuntimeError: no valid sample here")
        expect(page.locator("#token-form")).to_have_count(0)
        link = page.locator("#shards tbody tr").first.locator("a.download")
        assert link.get_attribute("href") == f"/v1/jobs/{job_id}/shards/shard-000000.mcap"
        with page.expect_download() as download:
            link.click()
        saved = tmp_path / "got.mcap"
        download.value.save_as(saved)
        listed = Manifest.load(server.data / "jobs" / job_id).shards[0]
        assert hashlib.sha256(saved.read_bytes()).hexdigest() == listed.sha256
        ctx.close()
