"""Headless Chromium for the tests: Debian's `chromium` (scripts/setup.sh installs it) driven by
Playwright with `executable_path` (Playwright's own browser download does not work here).

Use from a test module:

    pytest_plugins = ["browser"]  # the `chromium` session fixture

    def test_page(chromium, tmp_path):
        from browser import browser_page, page_screenshot_check  # after pytest rewrote it

        with browser_page(chromium, url) as run:
            expect(run.page.locator("#x")).to_be_visible()
        run.assert_no_errors()
        page_screenshot_check(run.page, tmp_path / "page.png")  # inside the with block

A test is skipped only when no Chromium executable can be found (with the reason); a missing
Playwright package is a setup error and fails.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_chromium() -> str | None:
    """$COLLAB_CHROMIUM if set, else the first of CHROMIUM_NAMES on PATH."""
    env = os.environ.get("COLLAB_CHROMIUM")
    if env:
        return env if Path(env).is_file() else None
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def launch_args() -> list[str]:
    # Chromium refuses to start its sandbox as root.
    return ["--no-sandbox"] if hasattr(os, "geteuid") and os.geteuid() == 0 else []


@contextmanager
def launch_chromium() -> Iterator:
    """A headless Chromium `Browser`, closed on exit; pytest.skip when there is none."""
    exe = find_chromium()
    if exe is None:
        pytest.skip(
            "no Chromium executable: looked for $COLLAB_CHROMIUM and "
            + ", ".join(CHROMIUM_NAMES)
            + " on PATH; scripts/setup.sh installs Debian's `chromium` when it runs as root or with sudo"
        )
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as e:  # a setup error, not a reason to skip
        pytest.fail(f"playwright is not installed ({e}): run scripts/setup.sh (python/requirements-dev.txt)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, headless=True, args=launch_args())
        try:
            yield browser
        finally:
            browser.close()


@pytest.fixture(scope="session")
def chromium():
    """One headless Chromium for the whole session."""
    with launch_chromium() as browser:
        yield browser


@dataclass
class PageRun:
    """A page and what went wrong on it: console errors, uncaught exceptions, failed requests
    and HTTP responses >= 400 (a missing stylesheet or favicon shows up here)."""

    page: object
    console_errors: list[str] = field(default_factory=list)
    page_errors: list[str] = field(default_factory=list)
    failed_requests: list[str] = field(default_factory=list)

    @property
    def errors(self) -> list[str]:
        return [*self.console_errors, *self.page_errors, *self.failed_requests]

    def assert_no_errors(self) -> None:
        assert not self.errors, "the page reported errors:\n" + "\n".join(self.errors)


@contextmanager
def browser_page(
    browser,
    url: str | None = None,
    *,
    viewport: tuple[int, int] = (1280, 900),
    extra_http_headers: dict[str, str] | None = None,
    wait_until: str = "load",
) -> Iterator[PageRun]:
    """A fresh context and page (own cookies, optional headers such as a bearer token), error
    listeners attached before `url` (if given) is loaded; closed on exit."""
    context = browser.new_context(
        viewport={"width": viewport[0], "height": viewport[1]},
        extra_http_headers=extra_http_headers,
    )
    try:
        page = context.new_page()
        run = PageRun(page)

        def on_console(msg) -> None:
            if msg.type == "error":
                run.console_errors.append(f"console: {msg.text}")

        def on_response(resp) -> None:
            if resp.status >= 400:
                run.failed_requests.append(f"HTTP {resp.status}: {resp.url}")

        page.on("console", on_console)
        page.on("pageerror", lambda e: run.page_errors.append(f"uncaught: {e}"))
        page.on("requestfailed", lambda r: run.failed_requests.append(f"request failed: {r.url} ({r.failure})"))
        page.on("response", on_response)
        if url is not None:
            page.goto(url, wait_until=wait_until)
        yield run
    finally:
        context.close()


def page_screenshot_check(
    page, path: str | os.PathLike, *, full_page: bool = True, min_ink: float = 0.01, min_colors: int = 8
) -> dict:
    """Takes a PNG screenshot to `path` and asserts it is not blank: more than `min_ink` of the
    pixels differ from the background (the most common colour) and at least `min_colors`
    distinct colours (quantised to 5 bits a channel) appear. Returns the measurements."""
    import numpy as np
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path), full_page=full_page)
    with Image.open(path) as im:
        rgb = np.asarray(im.convert("RGB"), dtype=np.int16)
    h, w, _ = rgb.shape
    assert h > 0 and w > 0, f"{path}: empty image"
    flat = rgb.reshape(-1, 3)
    q = flat >> 3
    codes, counts = np.unique((q[:, 0] << 10) | (q[:, 1] << 5) | q[:, 2], return_counts=True)
    top = int(codes[counts.argmax()])
    background = np.array([(top >> 10) & 31, (top >> 5) & 31, top & 31], dtype=np.int16) << 3
    ink = float((np.abs(flat - background).max(axis=1) > 24).mean())
    colors = len(codes)
    stats = {"width": w, "height": h, "ink": ink, "colors": colors, "background": background.tolist()}
    assert ink > min_ink, f"{path}: looks blank, only {ink:.2%} of pixels differ from the background {stats}"
    assert colors >= min_colors, f"{path}: only {colors} distinct colours {stats}"
    return stats
