"""The viser application: one ViewerApp per process, one ClientSession per browser tab.

Every tab gets its own GUI and scene (client.gui / client.scene), its own clock and camera, and a
render thread of its own, so several tabs can browse different sequences and moments at once."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import viser
from lidarbench.pipeline.manifest import Manifest, load_manifest
from lidarbench.web.viewer.browser import BrowserView
from lidarbench.web.viewer.calibration_view import CalibrationView
from lidarbench.web.viewer.client_link import page_query
from lidarbench.web.viewer.compare_view import CompareView
from lidarbench.web.viewer.context import HIDDEN_LABEL, ViewContext, extrinsic_sets
from lidarbench.web.viewer.data import ViewerSettings, ground_truth_hidden, sequence_files, sequence_names
from lidarbench.web.viewer.layout import (
    CONTROL_PLACEMENTS,
    DEFAULT_PANEL_HEIGHT,
    DEFAULT_PANEL_WIDTH,
    PLACEMENTS,
    Layout,
    place_controls,
    place_panel,
)
from lidarbench.web.viewer.links import Selection, parse_selection
from lidarbench.web.viewer.map_view import MapCache, MapLevels, MapView
from lidarbench.web.viewer.playback import Clock, FpsMeter, PoseTrack, identity_track, sensor_colour, step_stamp
from lidarbench.web.viewer.timeline import PresenceStrip, StreamRow, cursor_percent, slider_span

VIEWS = ("Browse", "Calibration", "Map", "Compare")
SPEEDS = ("0.25", "0.5", "1", "2", "4", "8")
HIDDEN_POLL_S = 3.0  # an admin may hide or show a sequence's ground truth while a tab shows it


def read_ground_truth(path: Path) -> Any:
    from lidarbench.pipeline.trajectory import read_trajectory

    return read_trajectory(path).trajectory


class ClientSession:
    """One browser tab: GUI, scene, clock and the views (the views' host, see host.ViewHost)."""

    def __init__(self, app: ViewerApp, client: viser.ClientHandle, selection: Selection,
                 layout: Layout | None = None) -> None:
        self.app, self.client, self.selection = app, client, selection
        self.layout = layout if layout is not None else Layout(client=client)
        self.lock = threading.RLock()
        self.clock = Clock(0.0, 0.0)
        self.fps = FpsMeter()
        self.context: ViewContext | None = None
        # A link's view wins over the one this browser used last.
        remembered = self.layout.get("view", "Browse")
        self.active_view = next(v for v in (selection.view, remembered, "Browse") if v in VIEWS)
        self._syncing = False
        self._dirty = True
        self._pending_sequence: str | None = None
        self._strip = PresenceStrip(())
        self._cursor: float | None = None
        self._last_hidden_check = time.perf_counter()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._loaded = threading.Event()
        self.last_error: str | None = None
        self._build_gui()
        self.views = {
            "Browse": BrowserView(self), "Calibration": CalibrationView(self),
            "Map": MapView(self), "Compare": CompareView(self),
        }
        names = self.sequence_dropdown.options
        wanted = selection.sequence
        match = next((n for n in names if wanted and n.lower() == wanted.lower()), None)
        if wanted and match is None:
            self.last_error = f"unknown sequence {wanted!r} in the link"
        self._pending_sequence = match or names[0]
        self.sequence_dropdown.value = self._pending_sequence
        self._thread = threading.Thread(target=self._loop, name=f"viewer-client-{client.client_id}", daemon=True)
        self._thread.start()

    # --- GUI -------------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.client.gui
        settings = self.app.settings
        # viser's title bar already says "lidarbench": the header only links back.
        link = ""
        if settings.leaderboard_url:
            link = f'<a href="{settings.leaderboard_url}" target="_blank">← leaderboard</a>'
        self.header = gui.add_html(link, order=0, visible=bool(link))
        names = sequence_names(settings, self.app.manifest)
        self.sequence_dropdown = gui.add_dropdown("Sequence", tuple(names), order=1)
        self.hidden_label = gui.add_html(f"<b style='color:#e9a23b'>{HIDDEN_LABEL}</b>", order=1.5, visible=False)
        self.view_buttons = gui.add_button_group("View", VIEWS, order=2)
        with gui.add_folder("Timeline", order=3):
            self.status = gui.add_html("t = 0.00 s", order=0)
            self.slider = gui.add_slider("Time (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0)
            self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.presence = gui.add_html("")
            self.step_buttons = gui.add_button_group("Frame step", ("◀ prev", "next ▶"))
            self.speed = gui.add_dropdown("Speed (×)", SPEEDS, initial_value="1")
            self.loop = gui.add_checkbox("Loop", True, hint="start again at the end (else stop there)")
            gui.add_html("<small>keys: space play/pause · ←/→ frame step · ↑/↓ speed</small>")
        self._build_layout_gui()
        self._add_shortcuts()

        self.sequence_dropdown.on_update(lambda _: self._request_sequence(self.sequence_dropdown.value))
        self.view_buttons.on_click(lambda e: self.show_view(str(e.target.value)))
        self.slider.on_update(lambda _: self._on_slider())
        self.play_button.on_click(lambda _: self.set_playing(not self.clock.playing))
        self.step_buttons.on_click(lambda e: self.step(1 if "next" in str(e.target.value) else -1))
        self.layout.bind(self.speed, "timeline.speed")
        self.layout.bind(self.loop, "timeline.loop")
        self.speed.on_update(lambda _: self._set_speed())
        self.loop.on_update(lambda _: self._set_loop())

    def _build_layout_gui(self) -> None:
        """Where the images/IMU window sits and how big it is, remembered by this browser (layout.py)."""
        gui = self.client.gui
        with gui.add_folder("Layout", order=4, expand_by_default=False):
            self.controls_place = gui.add_dropdown("Controls", CONTROL_PLACEMENTS, initial_value=CONTROL_PLACEMENTS[0],
                                                   hint="this panel: floating over the scene, or docked beside it")
            self.panel_place = gui.add_dropdown("Side panel", PLACEMENTS, initial_value=PLACEMENTS[0],
                                                hint="the images and IMU window")
            self.panel_width = gui.add_slider("Panel width (px)", min=280, max=1200, step=20,
                                              initial_value=DEFAULT_PANEL_WIDTH)
            self.panel_height = gui.add_slider("Floating height (px)", min=200, max=1200, step=20,
                                               initial_value=DEFAULT_PANEL_HEIGHT)
            self.reset_layout = gui.add_button("Reset layout", hint="forget this browser's arrangement")
        for handle, name in ((self.panel_place, "layout.panel"), (self.panel_width, "layout.width"),
                             (self.panel_height, "layout.height")):
            self.layout.bind(handle, name)
            handle.on_update(lambda _: self._place_panels())
        self.reset_layout.on_click(lambda _: self._reset_layout())
        self.layout.bind(self.controls_place, "layout.controls")
        self.controls_place.on_update(lambda _: place_controls(gui.main_panel, str(self.controls_place.value)))
        if self.controls_place.value != CONTROL_PLACEMENTS[0]:  # a remembered dock; viser's default floats
            place_controls(gui.main_panel, str(self.controls_place.value))

    def place_side_panel(self, panel: Any) -> None:
        """Put a view's side panel where this browser's layout says."""
        place_panel(panel, str(self.panel_place.value), float(self.panel_width.value), float(self.panel_height.value))

    def _place_panels(self) -> None:
        for view in self.views.values():
            panel = getattr(view, "panel", None)
            if panel is not None:
                self.place_side_panel(panel)

    def _reset_layout(self) -> None:
        """Forget the stored arrangement; the views are built again with their defaults."""
        self.layout.clear()
        self.panel_place.value, self.panel_width.value = PLACEMENTS[0], DEFAULT_PANEL_WIDTH
        self.controls_place.value = CONTROL_PLACEMENTS[0]
        self.panel_height.value, self.speed.value, self.loop.value = DEFAULT_PANEL_HEIGHT, "1", True
        self.layout.clear()
        with self.lock:
            if self.context is not None:
                self._pending_sequence = self.context.files.name
        self._wake.set()

    def _add_shortcuts(self) -> None:
        """Foxglove's keys, as viser commands (they also appear in its command palette)."""
        gui = self.client.gui
        commands = (
            ("Play / pause", "space", lambda: self.set_playing(not self.clock.playing)),
            ("Next frame", "arrowright", lambda: self.step(1)),
            ("Previous frame", "arrowleft", lambda: self.step(-1)),
            ("Faster", "arrowup", lambda: self.change_speed(1)),
            ("Slower", "arrowdown", lambda: self.change_speed(-1)),
        )
        self.shortcuts = {}
        for label, key, action in commands:
            handle = gui.add_command(label, hotkey=key)  # type: ignore[arg-type]
            handle.on_trigger(lambda _, act=action: act())
            self.shortcuts[key] = handle

    def change_speed(self, direction: int) -> None:
        i = SPEEDS.index(self.speed.value) if self.speed.value in SPEEDS else SPEEDS.index("1")
        self.speed.value = SPEEDS[min(max(i + direction, 0), len(SPEEDS) - 1)]

    def _set_loop(self) -> None:
        with self.lock:
            self.clock.loop = bool(self.loop.value)

    def _request_sequence(self, name: str) -> None:
        with self.lock:
            if self.context is not None and self.context.files.name == name:
                return
            self._pending_sequence = name
        self._wake.set()

    def _on_slider(self) -> None:
        if self._syncing:
            return
        with self.lock:
            self.clock.seek(self.clock.start + float(self.slider.value))
            self._dirty = True
        self._wake.set()

    def _set_speed(self) -> None:
        with self.lock:
            self.clock.speed = float(self.speed.value)

    def set_playing(self, playing: bool) -> None:
        with self.lock:
            if playing and self.clock.t >= self.clock.end:  # Play at the end plays it again
                self.clock.seek(self.clock.start)
            self.clock.playing = playing
            self.play_button.label = "Pause" if playing else "Play"
            self.play_button.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY
        self._wake.set()

    def seek(self, t: float) -> None:
        """Jump to absolute sequence time t (seconds)."""
        with self.lock:
            self.clock.seek(t)
            self._dirty = True
        self._wake.set()

    def step(self, direction: int) -> None:
        """One frame of the reference stream (the first lidar, else the ground truth) forward/back."""
        with self.lock:
            self.set_playing(False)
            self.clock.seek(step_stamp(self.step_stamps(), self.clock.t, direction))
            self._dirty = True
        self._wake.set()

    def step_stamps(self) -> Any:
        import numpy as np

        ctx = self.context
        if ctx is not None and ctx.source is not None and ctx.source.lidars():
            return ctx.source.stamps(ctx.source.lidars()[0])
        if ctx is not None and ctx.track is not None:
            return ctx.track.stamps
        return np.zeros(0)

    def show_view(self, name: str) -> None:
        if name not in VIEWS:
            return
        self.layout.set("view", name)
        with self.lock:
            self.active_view = name
            for view_name, view in self.views.items():
                view.set_active(view_name == name)
            self._dirty = True
            if self.context is not None:
                self.views[name].frame_camera()
        self._wake.set()

    # --- sequence --------------------------------------------------------------------------------

    def _load_sequence(self, name: str) -> None:
        from lidarbench.web.viewer.source import SequenceSource

        app = self.app
        files = sequence_files(app.settings, name, app.manifest)
        ctx = ViewContext(self.client, app.settings, app.manifest, files, selection=self.selection,
                          gt_hidden=ground_truth_hidden(app.settings.database_url, files.name))
        ctx.extrinsic_sets, ctx.errors = extrinsic_sets(app.manifest, files)
        if files.bag is not None:
            try:
                ctx.source = SequenceSource(files.bag, app.manifest)
            except Exception as exc:  # a broken bag must not take the tab down
                ctx.errors.append(f"{files.bag}: {exc}")
        # The pose track comes from the ground-truth file: for a hidden sequence it is not read at
        # all, so the platform stays at the origin and the clouds in base_link.
        if files.ground_truth is not None and not ctx.gt_hidden:
            try:
                ctx.ground_truth = read_ground_truth(files.ground_truth)
                ctx.track = PoseTrack(ctx.ground_truth)
            except Exception as exc:
                ctx.errors.append(f"{files.ground_truth}: {exc}")
        if ctx.track is None and ctx.source is not None and not ctx.gt_hidden:
            # No ground truth: the platform follows the bag's own pose stream (odometry), if it has one.
            try:
                found = ctx.source.platform_track()
            except Exception as exc:
                found = None
                ctx.errors.append(f"{files.bag}: platform pose stream: {exc}")
            if found is not None:
                ctx.platform_topic, trajectory = found
                ctx.track = PoseTrack(trajectory)
        start, end = self._time_range(ctx)
        if ctx.track is None:
            ctx.track = identity_track(start, end)
        old = self.context
        # Reloading the same sequence (its ground-truth setting changed) keeps the moment shown.
        keep_t = self.clock.t if old is not None and old.files.name == files.name else start
        with self.lock:
            self._loaded.clear()
            self.context = ctx
            self.clock = Clock(start, end, t=min(max(keep_t, start), end), speed=float(self.speed.value),
                               loop=bool(self.loop.value))
            self.set_playing(False)
            self._syncing = True
            self.slider.max = slider_span(start, end)
            has_time = self._has_time(ctx)
            for handle in (self.slider, self.play_button, self.step_buttons, self.speed, self.loop):
                handle.visible = has_time
            self._strip = PresenceStrip.of(self._presence(ctx), start, end)
            self._cursor = None
            self._update_cursor()
            self.slider.value = round(self.clock.t - start, 2)
            self._syncing = False
            self.hidden_label.visible = ctx.gt_hidden
            for view_name, view in self.views.items():
                view.load(ctx)
                view.set_active(view_name == self.active_view)
            self.views[self.active_view].frame_camera()
            self._dirty = True
            self._loaded.set()
        if old is not None and old.source is not None:
            old.source.close()

    def fit_time_range(self, start: float, end: float) -> None:
        """Make the timeline [start, end]: for a sequence without bag or ground truth, the span of
        the trajectories a view shows replaces the 0..1 placeholder."""
        with self.lock:
            if (start, end) == (self.clock.start, self.clock.end):
                return
            self.clock = Clock(start, end, speed=self.clock.speed, loop=self.clock.loop)
            self._syncing = True
            self.slider.max = slider_span(start, end)
            for handle in (self.slider, self.play_button, self.step_buttons, self.speed, self.loop):
                handle.visible = True
            self.slider.value = 0.0
            self._syncing = False
            self._strip = PresenceStrip(())
            self._cursor = None
            self._update_cursor()

    @staticmethod
    def _has_time(ctx: ViewContext) -> bool:
        """Whether the sequence has anything in time (a bag or a ground truth to play)."""
        return ctx.source is not None or (ctx.ground_truth is not None and len(ctx.ground_truth) > 1)

    def _update_cursor(self) -> None:
        """Move the strip's current-time cursor (the HTML is sent again only when it moved a step)."""
        clock = self.clock
        at = cursor_percent(clock.t, clock.start, clock.end)
        if at != self._cursor:
            self._cursor = at
            self.presence.content = self._strip.html(at)

    @staticmethod
    def _presence(ctx: ViewContext) -> list[StreamRow]:
        rows = []
        if ctx.source is not None:
            for key in ctx.source.lidars():
                rows.append(StreamRow(key, sensor_colour(key), ctx.source.stamps(key)))
            for key in ctx.source.imu_keys():
                rows.append(StreamRow(f"{key} IMU", (160, 160, 170), ctx.source.stamps(key, "imu")))
            for key, role in ctx.source.image_roles()[:4]:
                rows.append(StreamRow(f"{key} {role.split('_')[0]}", (120, 140, 160), ctx.source.stamps(key, role)))
        if ctx.ground_truth is not None:
            rows.append(StreamRow("ground truth", (235, 235, 235), ctx.ground_truth.stamps))
        return rows

    @staticmethod
    def _time_range(ctx: ViewContext) -> tuple[float, float]:
        if ctx.source is not None:
            return ctx.source.start, ctx.source.end
        if ctx.ground_truth is not None and len(ctx.ground_truth):
            return float(ctx.ground_truth.stamps.min()), float(ctx.ground_truth.stamps.max())
        return 0.0, 1.0

    # --- render loop -----------------------------------------------------------------------------

    def _loop(self) -> None:
        last = time.perf_counter()
        while not self._stop.is_set():
            # Ticks start at most 60 times a second while playing: the wait is what is left of
            # the period after the last tick's render, not a full period on top of it.
            period = 1 / 60 if self.clock.playing else 0.25
            self._wake.wait(timeout=max(0.0, period - (time.perf_counter() - last)))
            self._wake.clear()
            if self._stop.is_set():
                break
            now = time.perf_counter()
            try:
                # The clock advances by the wall time since the previous tick began, render time
                # included, so playback keeps real time (skipping frames) when rendering is slow.
                self._tick(now - last)
            except Exception as exc:  # keep the tab alive; show what went wrong
                self.last_error = f"{type(exc).__name__}: {exc}"
                self.status.content = f"<span style='color:#e55'>{self.last_error}</span>"
            last = now

    def recheck_hidden(self) -> bool:
        """Read the ground-truth setting again; reload the sequence when it changed. True if it did."""
        ctx = self.context
        self._last_hidden_check = time.perf_counter()
        if ctx is None or ground_truth_hidden(self.app.settings.database_url, ctx.files.name) == ctx.gt_hidden:
            return False
        with self.lock:
            if self._pending_sequence is None:
                self._pending_sequence = ctx.files.name
        self._wake.set()
        return True

    def _tick(self, wall_dt: float) -> None:
        if time.perf_counter() - self._last_hidden_check > HIDDEN_POLL_S:
            self.recheck_hidden()
        pending, self._pending_sequence = self._pending_sequence, None
        if pending is not None:
            self.status.content = f"loading {pending} …"
            self._load_sequence(pending)
        with self.lock:
            if self.context is None:
                return
            was_playing = self.clock.playing
            moved = self.clock.advance(wall_dt)
            if was_playing and not self.clock.playing:  # the end, with loop off: the button says Play again
                self.set_playing(False)
            if moved or self._dirty:
                self._syncing = True
                self.slider.value = round(self.clock.t - self.clock.start, 2)
                self._syncing = False
                self._update_cursor()
            if not (moved or self._dirty):
                return
            self._dirty = False
            view = self.views[self.active_view]
            with self.client.atomic():
                rendered = view.update(self.clock.t)
            if rendered:
                self.fps.tick()
            self._show_status()

    def _show_status(self) -> None:
        ctx = self.context
        rel = self.clock.t - self.clock.start
        if ctx is not None and not self._has_time(ctx) and self.slider.max <= 0.01:
            parts = [f"<b>{ctx.files.name}</b>: no bag and no ground truth here, nothing on the timeline", ""]
        else:
            span = slider_span(self.clock.start, self.clock.end)
            parts = [f"<b>{ctx.files.name if ctx else ''}</b> t = {rel:6.2f} s / {span:.2f} s",
                     f"{self.fps.fps:4.1f} fps"]
        if ctx is not None and ctx.errors:
            parts.append("<br><span style='color:#e95'>" + "<br>".join(ctx.errors[-3:]) + "</span>")
        self.status.content = " · ".join(p for p in parts[:2] if p) + "".join(parts[2:])

    def request_render(self) -> None:
        """A view's control changed: render the active view again on the next tick."""
        with self.lock:
            self._dirty = True
        self._wake.set()

    def map_levels(self, path: Path) -> MapLevels:
        return self.app.maps.get(path)

    def render_now(self) -> None:
        """Render the active view at the current time synchronously (tests, bench)."""
        with self.lock:
            self._dirty = True
        self._tick(0.0)

    def wait_loaded(self, timeout: float = 30.0) -> ViewContext:
        deadline = time.time() + timeout
        while time.time() < deadline:
            if self._loaded.wait(0.05) and self._pending_sequence is None and self.context is not None:
                return self.context
        raise TimeoutError(f"sequence did not load within {timeout}s ({self.last_error})")

    def signal_stop(self) -> None:
        """Ask the render thread to end (returns at once; close() waits for it)."""
        self._stop.set()
        self._wake.set()

    def close(self) -> None:
        self.signal_stop()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=5)
        for view in self.views.values():
            view.close()
            view.shutdown()
        if self.context is not None and self.context.source is not None:
            self.context.source.close()


class ViewerApp:
    """The viser server and its per-tab sessions. Non-blocking: viser serves from its own thread."""

    def __init__(self, settings: ViewerSettings, manifest: Manifest | None = None) -> None:
        self.settings = settings
        self.manifest = manifest or load_manifest(settings.manifest_path)
        self.server = viser.ViserServer(host=settings.host, port=settings.port, label="lidarbench",
                                        verbose=settings.verbose)
        self.sessions: dict[int, ClientSession] = {}
        self.maps = MapCache()
        self._lock = threading.Lock()
        self._stopped = False
        self.server.gui.configure_theme(dark_mode=True, control_width="large")
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.settings.host if self.settings.host not in ("0.0.0.0", "::") else "localhost"
        return f"http://{host}:{self.port}/"

    def _on_connect(self, client: viser.ClientHandle) -> None:
        if self._stopped:
            return
        selection = parse_selection(page_query(client))
        session = ClientSession(self, client, selection, Layout.read(client))
        with self._lock:
            stopped = self._stopped
            if not stopped:
                self.sessions[client.client_id] = session
        if stopped:  # stop() ran while this tab was being set up
            session.close()

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()

    def wait_for_sessions(self, count: int, timeout: float = 30.0) -> list[ClientSession]:
        deadline = time.time() + timeout
        while time.time() < deadline:
            with self._lock:
                if len(self.sessions) >= count:
                    return list(self.sessions.values())
            time.sleep(0.05)
        raise TimeoutError(f"{count} viewer tab(s) did not connect within {timeout}s")

    def stop(self) -> None:
        """End every tab's threads and the viser server; the port is free when this returns.
        Safe to call twice (serve's shutdown path and atexit may both get here)."""
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
            sessions = list(self.sessions.values())
            self.sessions.clear()
        for s in sessions:  # all at once, then wait: a tab busy loading must not hold up the others
            s.signal_stop()
        for s in sessions:
            s.close()
        self.server.stop()


def start_viewer(settings: ViewerSettings) -> ViewerApp:
    """Start the viewer in the background and return it (`.url`, `.stop()`); for `lidarbench serve`.

    Returns as soon as the port is bound (nothing is read from the data directory until a tab
    connects). viser takes the next free port when settings.port is busy: print `.url`, not the
    requested port. `.stop()` releases the port and ends the viewer's threads."""
    return ViewerApp(settings)
