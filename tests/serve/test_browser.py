"""The page in a real browser: headless Chromium (Debian's `chromium`, driven by the
`playwright` package of the test extra; no browser download) opens the page of the live
server, submits a prompt, waits for the animation and checks the canvas shows the skeleton.

Skips with the reason when Chromium or playwright is missing (`.ci/run` installs Chromium)."""

from __future__ import annotations

import importlib.util
import io
import os
import shutil

import numpy as np
import pytest

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def chromium() -> str | None:
    """Debian's chromium (or $TCAT2M_CHROMIUM), when it is an executable."""
    path = os.environ.get("TCAT2M_CHROMIUM") or shutil.which("chromium") \
        or shutil.which("chromium-browser")
    return path if path and os.access(path, os.X_OK) else None


# Checked at collection, before the session's server is built for nothing.
pytestmark = [
    pytest.mark.skipif(chromium() is None, reason="no Chromium installed (apt-get install "
                       "chromium, or set TCAT2M_CHROMIUM): the serve page's browser test skips"),
    pytest.mark.skipif(importlib.util.find_spec("playwright") is None,
                       reason="playwright is not installed (pip install '.[test]'): the serve "
                              "page's browser test skips"),
]


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium(), args=FLAGS)  # a fresh profile
        yield b
        b.close()


def colour_pixels(png: bytes, colour: str, tolerance: int = 12) -> int:
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    rgb = np.asarray([int(colour[i:i + 2], 16) for i in (1, 3, 5)])
    return int(np.sum(np.all(np.abs(image - rgb) <= tolerance, axis=-1)))


def test_page_generates_and_animates_the_skeleton(browser, live):
    page = browser.new_page(viewport={"width": 1100, "height": 700})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("requestfailed", lambda r: errors.append(f"{r.url}: {r.failure}"))
    page.goto(live.url)
    page.wait_for_selector("body[data-state=ready]", timeout=30_000)
    canvas = page.locator("#canvas-box")
    palette = page.evaluate("window.tcat2m.palette")
    before = canvas.screenshot()
    assert sum(colour_pixels(before, c) for c in palette) == 0  # no skeleton before a motion

    page.fill("#prompt", "a person walks forward")
    page.fill("#length", "120")
    page.click("#generate")
    page.wait_for_selector("body[data-state=playing]", timeout=60_000)
    assert "120 frames" in page.inner_text("#status")
    first = int(page.get_attribute("body", "data-frame"))
    page.wait_for_function(f"Number(document.body.dataset.frame) > {first + 5}",
                           timeout=30_000)  # it plays
    shot = canvas.screenshot()
    counts = {c: colour_pixels(shot, c) for c in palette}
    assert sum(n >= 20 for n in counts.values()) >= 4, counts  # legs, spine, arms drawn

    page.click("#play")  # pause: the frame stays
    paused = page.get_attribute("body", "data-frame")
    page.wait_for_timeout(400)
    assert page.get_attribute("body", "data-frame") == paused
    assert page.get_attribute("body", "data-state") == "paused"

    first_id = page.evaluate("window.tcat2m.state.motion.doc.id")
    page.fill("#edit-start", "40")
    page.fill("#edit-end", "80")
    page.fill("#edit-prompt", "a person jumps")
    page.click("#edit")
    page.wait_for_function(f"window.tcat2m.state.motion.doc.id !== '{first_id}'",
                           timeout=60_000)
    doc = page.evaluate("window.tcat2m.state.motion.doc")
    assert (doc["start"], doc["end"], doc["samples"][0]["length"]) == (40, 80, 120)
    links = page.locator("#downloads a")
    assert {links.nth(i).text_content() for i in range(links.count())} >= {"BVH", "GIF"}
    assert errors == []
    page.close()
