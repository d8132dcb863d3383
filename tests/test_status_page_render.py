"""The status page (src/service/status_page.rs) in headless Chromium: a representative view
rendered by the Rust unit test `sample` (no server), loaded from file://, checked through
Playwright locators, the console and a screenshot."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

# The `chromium` fixture. Its helpers are imported in the tests, after pytest has imported
# the plugin with assertion rewriting (a module-level import would come first and lose it).
pytest_plugins = ["browser"]

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_TEST = "service::status_page::tests::sample"


@pytest.fixture(scope="module")
def sample_html(tmp_path_factory) -> Path:
    """The sample page, written by the Rust unit test `sample` with $COLLAB_STATUS_SAMPLE_OUT
    set. The cargo selection is scripts/test.sh's (release, the workspace less collab-py), so
    after its `cargo test` this reuses the built test binaries: `-p collab` alone resolves
    other features and would rebuild. CARGO_TARGET_DIR comes from the environment."""
    cargo = shutil.which("cargo")
    if cargo is None:
        pytest.fail("cargo is not on PATH (the sample page is rendered by a Rust unit test)")
    out = tmp_path_factory.mktemp("status_page") / "sample.html"
    cmd = [cargo, "test", "--release", "--workspace", "--exclude", "collab-py", "--lib", SAMPLE_TEST, "--", "--exact"]
    proc = subprocess.run(
        cmd,
        cwd=ROOT,
        env={**os.environ, "COLLAB_STATUS_SAMPLE_OUT": str(out)},
        capture_output=True,
        text=True,
        timeout=3600,  # a cold build of the crate's tests
    )
    assert proc.returncode == 0, f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    assert f"test {SAMPLE_TEST} ... ok" in proc.stdout, f"the sample test did not run:\n{proc.stdout}"
    assert out.is_file(), f"{SAMPLE_TEST} wrote no {out}"
    return out


def test_status_page_renders_in_chromium(chromium, sample_html: Path, tmp_path: Path):
    from playwright.sync_api import expect

    from browser import browser_page, page_screenshot_check

    t0 = time.monotonic()
    with browser_page(chromium, sample_html.as_uri()) as run:
        page = run.page
        expect(page).to_have_title("collab status")
        expect(page.locator("#datasets tr.dataset")).to_have_count(2)

        model = page.locator("#model-mt10-vla")
        expect(model).to_be_visible()
        badge = model.locator(".phase.phase-training")
        expect(badge).to_be_visible()
        expect(badge).to_have_text("training")

        buffer = page.locator("#buffer-mt10-vla")
        expect(buffer).to_be_visible()
        frames = buffer.locator("progress.fill-frames")
        expect(frames).to_be_visible()
        assert frames.evaluate("p => p.position") == pytest.approx(1250 / 2000)
        expect(buffer).to_contain_text("1250 / 2000 frames")
        expect(buffer).to_contain_text("7 / 10 episodes")

        jobs = page.locator("#jobs-mt10-vla tbody tr.job")
        expect(jobs).to_have_count(2)
        running = page.locator('#jobs-mt10-vla tr.job[data-job="train-mt10-vla-4"]')
        expect(running.locator("progress")).to_be_visible()
        assert running.locator("progress").evaluate("p => p.value") == pytest.approx(0.42)
        expect(running).to_contain_text("42%")

        versions = page.locator("#versions-mt10-vla tbody tr.version")
        expect(versions).to_have_count(4)
        production = page.locator("#versions-mt10-vla tr.version.production")
        expect(production).to_have_count(1)
        expect(production).to_have_attribute("data-version", "2")
        expect(production.locator(".alias-production")).to_be_visible()
        rejected = page.locator('#versions-mt10-vla tr.version[data-version="3"]')
        expect(rejected.locator(".outcome-fail")).to_be_visible()
        expect(rejected.locator("ul.reasons li")).to_have_count(2)

        chart = page.locator("#chart-mt10-vla svg")
        expect(chart).to_be_visible()
        circles = chart.locator("circle")
        expect(circles).to_have_count(3)
        for i in range(3):
            expect(circles.nth(i)).to_be_visible()
        expect(chart.locator("circle.point.production")).to_have_count(1)
        box = circles.first.bounding_box()
        assert box is not None and box["width"] > 4 and box["height"] > 4, box

        # The model with nothing yet: its empty states render too.
        fresh = page.locator("#model-fresh")
        expect(fresh.locator(".phase.phase-collecting")).to_be_visible()
        expect(page.locator("#chart-fresh")).to_contain_text("No evaluated versions yet")
        expect(page.locator("#chart-fresh circle")).to_have_count(0)

        stats = page_screenshot_check(page, tmp_path / "status.png")
        assert stats["height"] > 900, stats  # the full page, both models
    run.assert_no_errors()
    elapsed = time.monotonic() - t0
    print(f"status page in Chromium: {elapsed:.2f} s, screenshot {stats}")
