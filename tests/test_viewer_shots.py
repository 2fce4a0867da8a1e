"""Screenshots of every viewer view for a person to look at (only with LIDARBENCH_SHOTS=DIR): a real
sequence without a bag (Indoor06: its shipped ground truth and the demo's scored submissions) and the
demo's digital twin (bag, built map, scene mesh), on the data `lidarbench demo --prepare-only` makes.
LIDARBENCH_SHOTS_DATA=DIR reuses (or keeps) that data directory."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from headless import canvas_variance
from lidarbench.web.viewer.app import VIEWS, ViewerApp
from lidarbench.web.viewer.data import ViewerSettings
from lidarbench.web.viewer.links import viewer_link
from viewer_support import open_tab, until

from lidarbench.commands.demo import DEMO_SEQUENCE

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def shots_dir() -> Path:
    target = os.environ.get("LIDARBENCH_SHOTS")
    if not target:
        pytest.skip("set LIDARBENCH_SHOTS=DIR to write screenshots")
    out = Path(target)
    out.mkdir(parents=True, exist_ok=True)
    return out


@pytest.fixture(scope="module")
def demo_data(shots_dir, tmp_path_factory) -> Path:
    data = Path(os.environ.get("LIDARBENCH_SHOTS_DATA") or tmp_path_factory.mktemp("shots") / "var")
    subprocess.run([sys.executable, "-m", "lidarbench", "demo", "--prepare-only", "--no-baselines", "--data",
                    str(data), "--duration", "8", "--resolution", "1024x10"], check=True, capture_output=True)
    return data


def _settle(session, view: str) -> None:
    """Wait until the view has drawn what it draws (the first render of a map or a cloud takes a while)."""
    v = session.views[view]
    if view == "Browse" and session.context.source is not None:
        until(lambda: any(n.startswith("lidar/") for n in v.nodes), timeout=60, what="clouds")
    elif view == "Browse":
        until(lambda: "gt_path" in v.nodes, timeout=60, what="the path")
    elif view == "Calibration" and session.context.source is not None:
        until(lambda: v._rendered is not None, timeout=90, what="the overlay")
    elif view == "Map":
        until(lambda: v.shown or "gt" in v.nodes, timeout=90, what="the map or path")
    elif view == "Compare":
        until(lambda: not v.checks or v.overlays, timeout=60, what="the runs")


def _close_software_rendering_notice(page) -> None:
    """viser tells a SwiftShader page that WebGL runs in software; the note would cover the scene."""
    notice = page.locator(".mantine-Notification-root", has_text="Software WebGL")
    try:
        notice.locator("button").first.click(timeout=3000)
        notice.wait_for(state="hidden", timeout=3000)
    except Exception:  # no notice on this page (a real GPU), or it is gone already
        pass


@pytest.mark.parametrize("sequence", ["Indoor06", DEMO_SEQUENCE])
def test_screenshots_of_every_view(shots_dir, demo_data, browser, sequence):
    app = ViewerApp(ViewerSettings(data_dir=demo_data, port=0))
    try:
        world = {"app": app, "browser": browser}
        for view in VIEWS:
            page, s = open_tab(world, viewer_link(app.url, sequence, view=view), viewport=(1400, 900))
            if view == "Compare":
                for check in list(s.views["Compare"].checks.values())[:3]:
                    check.value = True
            s.seek(s.clock.start + (s.clock.end - s.clock.start) * 0.4)
            _settle(s, view)
            time.sleep(3.0)  # SwiftShader draws a few frames behind
            _close_software_rendering_notice(page)
            png = page.screenshot(path=str(shots_dir / f"{sequence}-{view.lower()}.png"), timeout=90_000)
            assert canvas_variance(png) > 50.0
            page.close()
    finally:
        app.stop()
