"""Headless Chromium pages on the viewer, for the browser tests and bench/viewer.py (SwiftShader
WebGL; Playwright drives the system Chromium, its own browser download is not used)."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator
from typing import Any

import numpy as np

CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]


@contextlib.contextmanager
def chromium() -> Iterator[Any]:
    """A Playwright Browser on /usr/bin/chromium (or whatever `chromium` is on PATH)."""
    from playwright.sync_api import sync_playwright

    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise RuntimeError("chromium is not installed (scripts/install-os-deps.sh installs it)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS, headless=True)
        try:
            yield browser
        finally:
            browser.close()


def canvas_variance(png: bytes) -> float:
    """Pixel variance of a screenshot (a blank canvas is ~0)."""
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=np.float32)
    return float(img.var())


def count_animation_frames(page: Any, seconds: float) -> float:
    """Client-side frames per second: requestAnimationFrame callbacks counted over `seconds`."""
    return float(page.evaluate(
        """(ms) => new Promise(resolve => {
            let n = 0; const t0 = performance.now();
            function f(now) { n++; if (now - t0 < ms) requestAnimationFrame(f);
                              else resolve(n * 1000 / (now - t0)); }
            requestAnimationFrame(f);
        })""",
        seconds * 1000.0,
    ))
