"""Helpers for the viewer's browser tests (no tests here): open a tab on an in-process ViewerApp and
wait for the server-side session it creates."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def open_tab(world: dict[str, Any], link: str, viewport: tuple[int, int] = (1100, 750)) -> tuple[Any, Any]:
    """A new browser page on `link` and the viewer session (web.viewer.app.ClientSession) it opened."""
    app = world["app"]
    before = set(app.sessions)
    page = world["browser"].new_page(viewport={"width": viewport[0], "height": viewport[1]})
    page.goto(link)
    deadline = time.time() + 90  # the viewer reads the link from the page first (client_link.page_query)
    while time.time() < deadline:
        new = set(app.sessions) - before
        if new:
            session = app.sessions[max(new)]
            session.wait_loaded()
            return page, session
        time.sleep(0.05)
    raise TimeoutError("the page did not connect")


def until(predicate: Callable[[], bool], timeout: float = 20.0, what: str = "condition") -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def write_camera_bag(seq_dir: Path, fisheye: bool = True) -> None:
    """A one-second bag with the cameras the twin does not simulate (L515 colour, T265 fisheye) and one
    VLP-16 cloud stream with intensities, so Browse has something to play and its side panel images."""
    from lidarbench.pipeline.bags.layouts import VELODYNE_DTYPE
    from lidarbench.pipeline.bags.writer import BagWriter

    seq_dir.mkdir(parents=True)
    rng = np.random.default_rng(5)
    with BagWriter(seq_dir / "cams.bag") as bag:
        for i in range(10):
            t = 1_700_000_000.0 + i * 0.1
            cloud = np.zeros(2000, VELODYNE_DTYPE)
            cloud["x"], cloud["y"], cloud["z"] = rng.uniform(-5, 5, (3, 2000))
            cloud["intensity"] = rng.uniform(0, 100, 2000)
            bag.pointcloud2("Velo", t, cloud)
            colour = np.zeros((48, 64, 3), np.uint8)
            colour[:, :, 0] = np.linspace(0, 255, 64, dtype=np.uint8)
            colour[:, :, 1] = i * 20
            bag.image("L515", "color_image", t, colour, "rgb8")
            if fisheye:
                bag.image("T265", "fisheye1_image", t, rng.integers(0, 255, (80, 80), dtype=np.uint8), "mono8")
