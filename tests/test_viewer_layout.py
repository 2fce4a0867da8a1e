"""The viewer remembers a browser's arrangement (view, side-panel placement and size, display
settings) in that browser's localStorage: a reload in the same browser context gets it back, a new
context (another browser) starts from the defaults. And the timeline strip's cursor follows the
clock. Headless Chromium and the server-side state."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import viser
from lidarbench.web.viewer.app import ViewerApp
from lidarbench.web.viewer.data import ViewerSettings
from lidarbench.web.viewer.layout import STORAGE_KEY, Layout
from lidarbench.web.viewer.links import viewer_link
from lidarbench.web.viewer.timeline import cursor_percent
from viewer_support import until, write_camera_bag

SEQ = "Cams01"


@pytest.fixture(scope="module")
def world(tmp_path_factory, browser):
    data = tmp_path_factory.mktemp("layout") / "data"
    write_camera_bag(data / "sequences" / SEQ, fisheye=False)
    app = ViewerApp(ViewerSettings(data_dir=data, port=0))
    yield {"app": app, "browser": browser}
    app.stop()


def _session_of(app: ViewerApp, before: set[int]):
    deadline = time.time() + 90
    while time.time() < deadline:
        new = set(app.sessions) - before
        if new:
            session = app.sessions[max(new)]
            session.wait_loaded()
            return session
        time.sleep(0.05)
    raise TimeoutError("the page did not connect")


def _open(world, context, link: str):
    before = set(world["app"].sessions)
    page = context.new_page()
    page.goto(link)
    return page, _session_of(world["app"], before)


@pytest.mark.browser
@pytest.mark.slow
def test_a_reload_keeps_the_arrangement_and_another_browser_gets_the_defaults(world):
    app = world["app"]
    link = viewer_link(app.url, SEQ)
    mine = world["browser"].new_context(viewport={"width": 1100, "height": 750})
    page, s = _open(world, mine, link)
    browse = s.views["Browse"]
    assert browse.panel is not None and s.panel_place.value == "docked right"
    # What a user changes in the panel (server-side assignment runs the same callbacks).
    browse.colour_by.value = "height"
    browse.accumulate.value = 5
    browse.budget.value = 120_000
    s.panel_place.value = "floating"
    s.panel_width.value = 640
    s.speed.value = "2"
    s.show_view("Map")
    s.views["Map"].point_size.value = 0.05

    def stored() -> dict:
        text = page.evaluate(f"() => localStorage.getItem('viser-user:{STORAGE_KEY}')")
        return json.loads(text) if text else {}

    until(lambda: stored().get("view") == "Map" and stored().get("map.point_size") == 0.05, what="layout stored")
    assert stored()["browse.colour_by"] == "height" and stored()["layout.panel"] == "floating"

    before = set(app.sessions)
    page.reload()
    again = _session_of(app, before)
    assert again is not s
    assert again.active_view == "Map" and again.views["Map"].root.visible
    b = again.views["Browse"]
    assert (b.colour_by.value, b.accumulate.value, b.budget.value) == ("height", 5, 120_000)
    assert again.panel_place.value == "floating" and again.panel_width.value == 640
    assert again.speed.value == "2" and again.clock.speed == 2.0
    assert again.views["Map"].point_size.value == 0.05
    # Restored settings are used, not only shown: the clouds are coloured by height.
    again.show_view("Browse")
    again.seek(again.clock.start + 0.65)
    until(lambda: len(b._rendered.get("Velo", ((),))[0]) == 5, what="5 accumulated frames")
    assert np.asarray(b.nodes["lidar/Velo"].colors).ndim == 2  # per point, by height

    # Another browser (a fresh context has its own localStorage): the defaults.
    other = world["browser"].new_context(viewport={"width": 1100, "height": 750})
    page_b, fresh = _open(world, other, link)
    assert fresh.active_view == "Browse" and fresh.panel_place.value == "docked right"
    assert fresh.views["Browse"].colour_by.value == "sensor" and fresh.views["Browse"].accumulate.value == 1
    assert fresh.speed.value == "1"

    # Reset layout forgets it: the next load of that browser gets the defaults.
    again._reset_layout()
    until(lambda: page.evaluate(f"() => localStorage.getItem('viser-user:{STORAGE_KEY}')") is None,
          what="stored layout removed")
    mine.close()
    other.close()


def test_a_stored_layout_is_user_input():
    """Garbage, oversized or mistyped values give the defaults; values a control rejects are skipped."""
    assert Layout.parse("{not json").values == {}
    assert Layout.parse("[1, 2]").values == {}
    assert Layout.parse(json.dumps({"x": "y" * 20_000})).values == {}
    layout = Layout.parse(json.dumps({"view": 3, "a": {"nested": 1}, "speed": "2"}))
    assert layout.get("view", "Browse") == "Browse" and "a" not in layout.values
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        layout = Layout.parse(json.dumps({"d": "nope", "s": 9.0, "c": "yes", "ok": "b", "n": 3}))
        dropdown = layout.bind(server.gui.add_dropdown("d", ("a", "b")), "d")
        slider = layout.bind(server.gui.add_slider("s", min=0.0, max=1.0, step=0.1, initial_value=0.5), "s")
        check = layout.bind(server.gui.add_checkbox("c", False), "c")
        good = layout.bind(server.gui.add_dropdown("ok", ("a", "b")), "ok")
        count = layout.bind(server.gui.add_slider("n", min=1, max=20, step=1, initial_value=1), "n")
        assert (dropdown.value, slider.value, check.value, good.value, count.value) == ("a", 0.5, False, "b", 3)
        slider.value = 0.7
        assert layout.values["s"] == 0.7
    finally:
        server.stop()


@pytest.mark.browser
@pytest.mark.slow
def test_the_timeline_strip_cursor_follows_scrubbing_and_playback(world):
    app = world["app"]
    context = world["browser"].new_context(viewport={"width": 1100, "height": 750})
    page, s = _open(world, context, viewer_link(app.url, SEQ))

    def drawn_at() -> float:
        """The cursor's place on its strip in the page, in per cent of the strip's width."""
        return page.evaluate("""() => { const c = document.querySelector('.lb-cursor');
            if (!c) return -1; const r = c.getBoundingClientRect(), p = c.parentElement.getBoundingClientRect();
            return (r.left + r.width / 2 - p.left) / p.width * 100; }""")

    assert s.presence.content.count("lb-cursor") == 2  # one mark per row: Velo and the L515 images
    until(lambda: abs(drawn_at()) < 1.0, what="cursor at the start")
    s.seek(s.clock.start + 0.45)
    expected = cursor_percent(s.clock.t, s.clock.start, s.clock.end)
    assert 45 < expected < 55
    until(lambda: f"left:calc({expected:.2f}% - 1px)" in s.presence.content, what="cursor moved by a seek")
    until(lambda: abs(drawn_at() - expected) < 1.5, what=f"cursor drawn at {expected}%")
    s.seek(s.clock.start)
    s.speed.value = "0.25"
    s.set_playing(True)
    until(lambda: s.clock.t > s.clock.start + 0.2, what="playback")
    s.set_playing(False)
    at = cursor_percent(s.clock.t, s.clock.start, s.clock.end)
    until(lambda: f"left:calc({at:.2f}% - 1px)" in s.presence.content, what="cursor moved by playback")
    assert at > 20
    context.close()


def test_cursor_percent_is_clamped_and_stepped():
    assert cursor_percent(5.0, 0.0, 10.0) == 50.0
    assert cursor_percent(-1.0, 0.0, 10.0) == 0.0 and cursor_percent(11.0, 0.0, 10.0) == 100.0
    assert cursor_percent(1.0, 1.0, 1.0) == 0.0
    assert cursor_percent(3.337, 0.0, 10.0) == 33.25
