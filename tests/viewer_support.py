"""Helpers for the viewer's browser tests (no tests here): open a tab on an in-process ViewerApp and
wait for the server-side session it creates."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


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
