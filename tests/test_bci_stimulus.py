"""The SSVEP flicker page (`collab bci stimulus`) in headless Chromium: it measures the
display's refresh rate, and each target's luminance over frames, as drawn on the canvas,
flickers at its own frequency (the spectrum of the logged frames peaks there) with the
phase the configuration gives it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from collab.experts.bci.stimulus import StimulusConfig, StimulusServer

pytest_plugins = ["browser"]

FRAMES = 300  # 5 s at 60 Hz: a 0.2 Hz spectral resolution


def test_each_target_flickers_at_its_frequency_on_the_canvas(chromium, tmp_path):
    from browser import browser_page, page_screenshot_check

    cfg = StimulusConfig(targets=8, warmup_frames=30, log_frames=FRAMES)
    with StimulusServer(cfg) as server, browser_page(chromium, server.url, viewport=(800, 600)) as run:
        page = run.page
        page.wait_for_function(f"window.stimulus.log.length >= {FRAMES}", timeout=60_000)
        st = page.evaluate("({refresh: window.stimulus.refresh_hz, drops: window.stimulus.drops,"
                           " log: window.stimulus.log, pixels: window.stimulus.pixels})")
        page_screenshot_check(page, tmp_path / "stimulus.png", min_colors=3)
    run.assert_no_errors()
    refresh = st["refresh"]
    assert 20 <= refresh <= 250, f"refresh rate {refresh} Hz"
    pc = cfg.page_config()
    freqs, phases = np.array(pc["freqs"]), np.array(pc["phases"])
    k = np.array([e["k"] for e in st["log"]])
    assert (np.diff(k) == 1).all() and k[0] == 0
    lum = np.array([e["lum"] for e in st["log"]])  # frames x targets
    # The canvas holds what the page computed (8-bit grey at each box's centre).
    pixels = np.array(st["pixels"], dtype=float)
    np.testing.assert_allclose(pixels, np.round(255 * lum), atol=1)
    # The formula: sampled sinusoid at the measured refresh rate, with its phase.
    t = k[:, None] / refresh
    np.testing.assert_allclose(lum, 0.5 * (1 + np.sin(2 * np.pi * freqs[None, :] * t + phases[None, :])), atol=1e-9)
    # Each target's drawn luminance peaks at its frequency (zero-padded FFT of the pixels).
    n = 8 * len(k)
    spectrum_f = np.fft.rfftfreq(n, d=1.0 / refresh)
    for i, f in enumerate(freqs):
        x = pixels[:, i] - pixels[:, i].mean()
        peak = spectrum_f[np.argmax(np.abs(np.fft.rfft(x * np.hanning(len(x)), n)))]
        assert abs(peak - f) < 0.25, f"target {i}: peak at {peak:.2f} Hz, expected {f} Hz"
    # Neighbouring targets are phase-shifted as configured (joint frequency-phase modulation).
    assert phases[1] - phases[0] == pytest.approx(0.5 * np.pi)
    assert st["drops"] >= 0


def test_the_command_prints_its_url_and_refuses_bad_flags():
    bad = subprocess.run([sys.executable, "-m", "collab", "bci", "stimulus", "--targets", "12"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "targets=12" in bad.stderr
    p = subprocess.Popen([sys.executable, "-m", "collab", "bci", "stimulus", "--targets", "4"],
                         stdout=subprocess.PIPE, text=True)
    try:
        first = json.loads(p.stdout.readline())
        assert first["url"].startswith("http://127.0.0.1:")
        assert first["freqs"] == pytest.approx([8.0, 10 + 1 / 3, 12 + 2 / 3, 15.0])
        import urllib.request

        with urllib.request.urlopen(first["url"], timeout=10) as r:
            body = r.read().decode()
        assert '"moves": ["+x", "-x", "+y", "-y"]' in body and "requestAnimationFrame" in body
    finally:
        p.terminate()
        p.wait(timeout=30)
