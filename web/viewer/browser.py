"""The sequence browser: every lidar's frames over time in one scene, the platform and its trail,
images and IMU signals of the moment in the side panel."""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
from lidarbench.web.viewer.host import ViewHost
from lidarbench.web.viewer.playback import (
    COLOUR_MODES,
    DEFAULT_POINT_BUDGET,
    CloudFrame,
    Downsampler,
    colour_bar_html,
    colour_frames,
    frame_values,
    frames_window,
    path_values,
    polyline_segments,
    precision_for,
    prepare_cloud,
    scalar_range,
    segment_colours,
    sensor_colour,
)
from lidarbench.web.viewer.source import ImuSeries, image_to_rgb
from lidarbench.web.viewer.view import View

IMAGE_PERIOD_S = 0.2  # wall seconds between image refreshes (JPEG encoding is the cost)
PLOT_PERIOD_S = 0.25
IMU_WINDOW_S = 10.0
PATH_POINTS = 5000  # vertices of the drawn ground-truth path at most
UNITS = {"intensity": "", "height": " m", "time": " s"}


class FrameCache:
    """Prepared frames by (sensor, stamp, budget); the accumulate window re-uses older frames and
    the prefetch thread fills in the next ones."""

    def __init__(self, capacity: int = 96) -> None:
        self.capacity = capacity
        self._items: OrderedDict[tuple, CloudFrame] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple) -> CloudFrame | None:
        with self._lock:
            item = self._items.get(key)
            if item is not None:
                self._items.move_to_end(key)
            return item

    def put(self, key: tuple, frame: CloudFrame) -> None:
        with self._lock:
            self._items[key] = frame
            while len(self._items) > self.capacity:
                self._items.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


class BrowserView(View):
    title = "Browse"
    root_name = "/browse"

    def __init__(self, host: ViewHost) -> None:
        super().__init__(host)
        self.cache = FrameCache()
        self.sampler = Downsampler()
        self.toggles: dict[str, Any] = {}
        self.images: dict[tuple[str, str], Any] = {}
        self._image_stamps: dict[tuple[str, str], float] = {}
        self._last_images = 0.0
        self._last_plot = 0.0
        self._rendered: dict[str, tuple] = {}
        self._imu: dict[str, ImuSeries | None] = {}
        self._imu_loading: set[str] = set()
        self._generation = 0  # bumped per sequence: a loader of the previous one must not store its series
        self.imu_plot: Any = None
        self.panel: Any = None  # the dockable window of images and plots
        # Colour mapping per (mode, sensor): fixed at the first frame shown, so colours do not
        # flicker during playback and the colour bar stays true.
        self._ranges: dict[tuple[str, str], tuple[float, float]] = {}
        self.path_toggles: dict[tuple[str, str], Any] = {}
        self._paths: dict[tuple[str, str], tuple[np.ndarray, np.ndarray] | None] = {}
        self._paths_loading: set[tuple[str, str]] = set()
        self.frames_sent = 0
        self.points_sent = 0
        # Decoding the next frames while the current one is sent keeps both cores busy in playback.
        self._prefetch = ThreadPoolExecutor(max_workers=1, thread_name_prefix="viewer-prefetch")
        self._pending: dict[tuple, Future] = {}
        self._pending_lock = threading.Lock()

    # --- GUI ---------------------------------------------------------------------------------------

    def reset(self) -> None:
        self._generation += 1
        self.toggles.clear()
        self.images.clear()
        self._rendered.clear()
        self._image_stamps.clear()
        self.cache.clear()
        self._imu.clear()
        self._imu_loading.clear()
        self._ranges.clear()
        self.path_toggles.clear()
        self._paths.clear()
        self._paths_loading.clear()
        self.imu_plot = None
        self.panel = None
        self._last_images = self._last_plot = 0.0
        with self._pending_lock:
            for future in self._pending.values():
                future.cancel()
            self._pending.clear()

    def build_gui(self) -> None:
        gui, ctx = self.client.gui, self.ctx
        assert ctx is not None
        lidars = ctx.source.lidars() if ctx.source is not None else []
        if not lidars:
            shown = "its ground-truth path" if self._has_path() else "nothing to play back"
            gui.add_html(f"<i>No bag for this sequence: {shown}.</i>")
        for key in lidars:
            label = ctx.source.label(key) if ctx.source is not None else key
            self.toggles[key] = gui.add_checkbox(f"■ {label}", True, hint=f"show the {label} cloud")
        self.frames_note = gui.add_html(self._frames_note(lidars), visible=bool(lidars))
        self.colour_by = gui.add_dropdown("Colour by", COLOUR_MODES, initial_value="sensor", visible=bool(lidars))
        self.colour_bar = gui.add_html(self._legend(lidars), visible=bool(lidars))
        self.point_size = gui.add_slider("Point size", min=0.005, max=0.1, step=0.005, initial_value=0.02)
        self.budget = gui.add_slider("Point budget", min=5_000, max=400_000, step=5_000,
                                     initial_value=DEFAULT_POINT_BUDGET)
        self.full_res = gui.add_checkbox("Full resolution (no budget)", False)
        self.accumulate = gui.add_slider("Accumulate frames", min=1, max=20, step=1, initial_value=1,
                                         hint="each frame keeps its share of the budget: N frames, N times the points")
        for h in (self.point_size, self.budget, self.full_res, self.accumulate):
            h.visible = bool(lidars)
        has_path = self._has_path()
        # The whole ground-truth path is drawn in time colours: a trail over it would hide them.
        self.show_trail = gui.add_checkbox("Platform trail", not has_path)
        self.follow = gui.add_checkbox("Follow camera", False)
        self.show_path = gui.add_checkbox("Ground-truth path", has_path, visible=has_path)
        self.path_colour = gui.add_dropdown("Path colour", ("time", "speed"), initial_value="time", visible=has_path)
        self.path_bar = gui.add_html("", visible=has_path)
        # No pose stream of a hidden sequence is drawn: its MOCAP/GNSS streams are the ground truth.
        for key, role in ctx.source.paths() if ctx.source is not None and not ctx.gt_hidden else []:
            label = ctx.source.label(key) if ctx.source.is_topic_layer(key) else f"{ctx.source.label(key)} ({role})"
            self.path_toggles[(key, role)] = gui.add_checkbox(
                f"━ {label}", not has_path, hint="the stream's positions as a path")
        self.mesh_path = self.scene_mesh()
        self.show_mesh = gui.add_checkbox("Twin scene mesh", not lidars, visible=self.mesh_path is not None)
        # The display settings this browser chose last time (layout.py); the toggles are per bag.
        for handle, name in ((self.colour_by, "colour_by"), (self.point_size, "point_size"), (self.budget, "budget"),
                             (self.full_res, "full_res"), (self.accumulate, "accumulate"),
                             (self.show_trail, "trail"), (self.follow, "follow"), (self.path_colour, "path_colour")):
            self.host.layout.bind(handle, f"browse.{name}")
        for handle in [*self.toggles.values(), self.colour_by, self.point_size, self.budget, self.full_res,
                       self.accumulate, self.show_trail, self.follow, self.show_path, self.path_colour,
                       self.show_mesh, *self.path_toggles.values()]:
            handle.on_update(lambda _: self._mark())
        self._build_side_panel()

    def _frames_note(self, lidars: list[str]) -> str:
        """Which frame the clouds are drawn in, and what moves the platform, for a bag that is no TIERS
        recording (its clouds are placed by its own tf tree, not the TIERS extrinsics)."""
        ctx = self.ctx
        if ctx is None or ctx.source is None:
            return ""
        topics = [k for k in lidars if ctx.source.is_topic_layer(k)]
        parts = []
        if topics:
            links = ctx.source.frame_links()
            if links.root is None:
                parts.append("No /tf or /tf_static links the cloud frames: each cloud is drawn in its own frame ("
                             + ", ".join(ctx.source.frame_id(k) or "?" for k in topics) + ").")
            else:
                own = [ctx.source.frame_id(k) for k in topics if ctx.source.mount(k) is None]
                parts.append(f"Clouds in frame <b>{links.root}</b> (the bag's fixed tf transforms)."
                             + (f" Not linked, in their own frames: {', '.join(own)}." if own else ""))
        if ctx.platform_topic:
            parts.append(f"Platform: follows {ctx.platform_topic} (no ground truth).")
        return "<small>" + "<br>".join(parts) + "</small>" if parts else ""

    def _has_path(self) -> bool:
        ctx = self.ctx
        return ctx is not None and ctx.ground_truth is not None and not ctx.gt_hidden and len(ctx.ground_truth) > 1

    def _legend(self, lidars: list[str]) -> str:
        ctx = self.ctx
        labels = {k: (ctx.source.label(k) if ctx is not None and ctx.source is not None else k) for k in lidars}
        return " ".join(f"<span style='color:rgb{sensor_colour(k)}'>■</span> {labels[k]}" for k in lidars)

    def _build_side_panel(self) -> None:
        """Images and IMU plots in a window of their own, placed as this browser's layout says (docked
        right at a readable width by default); the user can also drag, resize or minimise it."""
        gui, ctx = self.client.gui, self.ctx
        assert ctx is not None
        roles = ctx.source.image_roles() if ctx.source is not None else []
        imus = ctx.source.imu_keys() if ctx.source is not None else []
        self.imu_plot = None
        if not roles and not imus:
            return
        self.panel = gui.add_panel()
        if roles:
            with self.panel.add_tab("Images", icon=None):
                for key, role in roles:
                    blank = np.zeros((8, 8, 3), np.uint8)
                    label = ctx.source.label(key)
                    self.images[(key, role)] = gui.add_image(blank, label=f"{label} {role.replace('_', ' ')}")
        if imus:
            from viser import uplot

            with self.panel.add_tab("IMU", icon=None):
                self.imu_sensor = gui.add_dropdown("IMU", tuple(imus))
                self.imu_signal = gui.add_dropdown("Signal", ("gyro", "accel"))
                zeros = np.zeros(2)
                self.imu_plot = gui.add_uplot(
                    (np.array([-IMU_WINDOW_S, 0.0]), zeros, zeros, zeros),
                    (uplot.Series(label="t (s)"), uplot.Series(label="x", stroke="#e55"),
                     uplot.Series(label="y", stroke="#5c5"), uplot.Series(label="z", stroke="#59f")),
                    title="IMU", aspect=1.6, scales={"x": {"time": False}},
                )
                for h in (self.imu_sensor, self.imu_signal):
                    h.on_update(lambda _: self._mark())
        self.host.place_side_panel(self.panel)

    def _mark(self) -> None:
        self._rendered.clear()
        self.mark()

    def build_scene(self) -> None:
        scene = self.client.scene
        self.node("grid", scene.add_grid(f"{self.root_name}/grid", width=40, height=40, cell_size=1.0,
                                         section_size=5.0, plane="xy"))
        self.node("platform", scene.add_frame(f"{self.root_name}/platform", axes_length=0.6, axes_radius=0.02))
        self.node("trail", scene.add_line_segments(f"{self.root_name}/trail", polyline_segments(np.zeros((2, 3))),
                                                   (255, 230, 80), thickness=3.0, thickness_units="screen"))

    def frame_camera(self) -> None:
        ctx = self.ctx
        if ctx is None or ctx.track is None:
            return
        if ctx.source is None and self._has_path():  # nothing but the path: show all of it
            pos = ctx.track.positions
            self.look(pos.mean(axis=0), max(float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0))), 5.0))
        else:
            self.look(ctx.track.pose(self.host.clock.t)[:3, 3], 14.0)

    def set_active(self, active: bool) -> None:
        super().set_active(active)
        if self.panel is not None:  # the images/IMU window belongs to this view: hidden with it
            self.panel.visible = active

    def close(self) -> None:
        super().close()
        if self.panel is not None:
            try:
                self.panel.remove()
            except Exception:  # the tab is gone
                pass
            self.panel = None

    # --- rendering -----------------------------------------------------------------------------------

    def _per_frame_budget(self, n_sensors: int) -> int | None:
        """The budget is per moment: shared by the lidars, and every accumulated frame gets the
        same share (accumulating adds density; it used to split the budget and add none)."""
        if self.full_res.value:
            return None
        return max(500, int(self.budget.value) // max(1, n_sensors))

    def _compute(self, ctx: Any, key: str, stamp: float, budget: int | None) -> CloudFrame:
        cache_key = (key, stamp, budget)
        frame = self.cache.get(cache_key)
        if frame is None:
            raw = ctx.source.cloud(key, stamp)
            frame = prepare_cloud(raw.points, key, raw.stamp, ctx.track.pose(raw.stamp) @ ctx.mount(key), budget,
                                  self.sampler, t0=ctx.source.start, stamp_ns=raw.stamp_ns)
            self.cache.put(cache_key, frame)
        return frame

    def _prepared(self, key: str, stamp: float, budget: int | None) -> CloudFrame:
        with self._pending_lock:
            future = self._pending.pop((key, stamp, budget), None)
        if future is not None:
            try:
                return future.result()
            except Exception:  # decode again in this thread and let the error surface here
                pass
        return self._compute(self.ctx, key, stamp, budget)

    def _prefetch_next(self, key: str, t: float, budget: int | None) -> None:
        ctx = self.ctx
        if ctx is None or ctx.source is None or not self.host.clock.playing:
            return
        stamps = ctx.source.stamps(key)
        i = int(np.searchsorted(stamps, t, side="right"))
        for stamp in stamps[i : i + 2]:
            cache_key = (key, float(stamp), budget)
            with self._pending_lock:
                if len(self._pending) > 32:  # seeks leave unused prefetches behind
                    self._pending.clear()
                if cache_key in self._pending or self.cache.get(cache_key) is not None:
                    continue
                self._pending[cache_key] = self._prefetch.submit(self._compute, ctx, key, float(stamp), budget)

    def update(self, t: float) -> bool:
        ctx = self.ctx
        if ctx is None:
            return False
        changed = self._update_clouds(t)
        self._update_path()
        self._update_pose_paths(t)
        self._update_mesh()
        self._update_platform(t)
        self._update_images(t)
        self._update_imu(t)
        return changed

    def _update_clouds(self, t: float) -> bool:
        ctx = self.ctx
        if ctx is None or ctx.source is None:
            return False
        visible = [k for k, cb in self.toggles.items() if cb.value]
        budget = self._per_frame_budget(len(visible))
        changed = False
        for key in self.toggles:
            name = f"lidar/{key}"
            if key not in visible:
                if name in self.nodes:
                    self.nodes[name].visible = False
                continue
            window = frames_window(ctx.source.stamps(key), t, int(self.accumulate.value))
            state = (tuple(window.tolist()), budget)
            if self._rendered.get(key) == state and name in self.nodes:
                self.nodes[name].visible = True
                continue
            frames = [self._prepared(key, float(s), budget) for s in window]
            xyz = np.concatenate([f.xyz for f in frames]) if frames else np.zeros((0, 3), np.float32)
            colours = colour_frames(frames, self.colour_by.value, key, self._range(key, frames))
            self._send_cloud(name, xyz, colours)
            self._rendered[key] = state
            self._prefetch_next(key, t, budget)
            self.frames_sent += 1
            self.points_sent += len(xyz)
            changed = True
        if changed:
            self._show_colour_bar(visible)
        return changed

    def _range(self, key: str, frames: list[CloudFrame]) -> tuple[float, float] | None:
        """The colour mapping of a sensor in the current mode: height is shared by all lidars (one
        bar), intensity is per sensor (their scales differ), time follows the shown window."""
        mode = self.colour_by.value
        if mode == "sensor" or not frames:
            return None
        if mode == "time":
            lo = min(float(f.time.min()) for f in frames if len(f.time)) if any(len(f.time) for f in frames) else 0.0
            self._ranges[("time", "")] = (lo, max(lo + 0.1, max(float(f.time.max()) for f in frames if len(f.time))))
            return self._ranges[("time", "")]
        slot = (mode, "" if mode == "height" else key)
        if slot not in self._ranges:
            self._ranges[slot] = scalar_range(frame_values(frames, mode))
        return self._ranges[slot]

    def _show_colour_bar(self, visible: list[str]) -> None:
        mode = self.colour_by.value
        if mode == "sensor":
            self.colour_bar.content = self._legend(list(self.toggles))
            return
        bars = []
        for (m, key), (lo, hi) in self._ranges.items():
            if m == mode and (not key or key in visible):
                label = {"height": "height (scene z)", "time": "time since start"}.get(m, f"{key} intensity")
                bars.append(colour_bar_html(lo, hi, label, UNITS[m], digits=0 if m == "intensity" else 2))
        self.colour_bar.content = "".join(bars)

    def _update_path(self) -> None:
        """The ground-truth path, coloured by time or speed, with its colour bar."""
        ctx = self.ctx
        if not self._has_path() or ctx is None or ctx.track is None:
            return
        state = (self.path_colour.value,)
        if self._rendered.get("_path") != state:
            track = ctx.track
            step = max(1, len(track.stamps) // PATH_POINTS)
            stamps, pos = track.stamps[::step], track.positions[::step]
            values = path_values(stamps, pos, self.path_colour.value)
            lo, hi = (0.0, float(values[-1])) if self.path_colour.value == "time" else scalar_range(values)
            old = self.nodes.pop("gt_path", None)
            if old is not None:
                old.remove()
            self.node("gt_path", self.client.scene.add_line_segments(
                f"{self.root_name}/gt_path", polyline_segments(pos), segment_colours(values, lo, hi),
                thickness=2.5, thickness_units="screen"))
            unit, label = (" s", "path: time since start") if state[0] == "time" else (" m/s", "path: speed")
            self.path_bar.content = colour_bar_html(lo, hi, label, unit)
            self._rendered["_path"] = state
        self.nodes["gt_path"].visible = bool(self.show_path.value)

    def _pose_path(self, slot: tuple[str, str]) -> tuple[np.ndarray, np.ndarray] | None:
        """A pose stream's path, read in the background the first time (every message is decoded)."""
        if slot in self._paths:
            return self._paths[slot]
        ctx = self.ctx
        if slot not in self._paths_loading and ctx is not None and ctx.source is not None:
            self._paths_loading.add(slot)
            source, generation = ctx.source, self._generation

            def load() -> None:
                try:
                    path: tuple[np.ndarray, np.ndarray] | None = source.pose_path(*slot)
                except Exception as exc:  # a damaged stream: say so, keep the tab
                    path = None
                    ctx.errors.append(f"{slot[0]} {slot[1]}: {exc}")
                if generation == self._generation:
                    self._paths[slot] = path
                    self._mark()

            threading.Thread(target=load, daemon=True).start()
        return None

    def _update_pose_paths(self, t: float) -> None:
        """Every PoseStamped / Odometry / NavSatFix stream of the bag as a path with a marker at t,
        in the scene frame (the ground truth's origin subtracted, as the platform's)."""
        ctx = self.ctx
        if ctx is None or ctx.track is None:
            return
        for slot, toggle in self.path_toggles.items():
            name = f"pose/{slot[0]}/{slot[1]}"
            if not toggle.value:
                for n in (name, f"{name}/now"):
                    if n in self.nodes:
                        self.nodes[n].visible = False
                continue
            path = self._pose_path(slot)
            if path is None or len(path[0]) == 0:
                continue
            stamps, positions = path
            positions = positions - ctx.track.origin
            if name not in self.nodes:
                colour = sensor_colour(slot[0] + slot[1])
                self.node(name, self.client.scene.add_line_segments(
                    self.scene_path(name), polyline_segments(positions), colour, thickness=2.5,
                    thickness_units="screen"))
                self.node(f"{name}/now", self.client.scene.add_icosphere(
                    self.scene_path(f"{name}/now"), radius=0.1, color=colour))
            self.nodes[name].visible = self.nodes[f"{name}/now"].visible = True
            self.nodes[f"{name}/now"].position = tuple(np.interp(t, stamps, positions[:, i]) for i in range(3))

    def _update_mesh(self) -> None:
        """The twin's scene mesh (in the track's scene frame), read once per sequence."""
        ctx = self.ctx
        if self.mesh_path is None or ctx is None or ctx.track is None:
            return
        if "mesh" not in self.nodes and self.show_mesh.value:
            self.add_scene_mesh("mesh", self.mesh_path, ctx.track.origin)
        if "mesh" in self.nodes:
            self.nodes["mesh"].visible = bool(self.show_mesh.value)

    def _send_cloud(self, name: str, xyz: np.ndarray, colours: np.ndarray) -> None:
        handle = self.nodes.get(name)
        precision = precision_for(xyz)
        size = float(self.point_size.value)
        if handle is None or handle.precision != precision:
            if handle is not None:
                handle.remove()
            self.node(name, self.client.scene.add_point_cloud(
                self.scene_path(name), xyz, colours, point_size=size, precision=precision,
                point_shape="square", point_shading="flat"))
            return
        handle.points = xyz
        handle.colors = colours
        handle.point_size = size
        handle.visible = True

    def shutdown(self) -> None:
        self._prefetch.shutdown(wait=False, cancel_futures=True)

    def _update_platform(self, t: float) -> None:
        ctx = self.ctx
        assert ctx is not None and ctx.track is not None
        pose = ctx.track.pose(t)
        from scipy.spatial.transform import Rotation

        x, y, z, w = Rotation.from_matrix(pose[:3, :3]).as_quat()
        platform = self.nodes["platform"]
        platform.position = tuple(pose[:3, 3])
        platform.wxyz = (w, x, y, z)
        trail = self.nodes["trail"]
        trail.visible = bool(self.show_trail.value)
        if self.show_trail.value:
            trail.points = polyline_segments(ctx.track.trail(t))
        # Follow mode moves the world under a still camera (the platform stays at the origin the
        # camera orbits): steadier than steering the client's camera controls every frame.
        if self.root is not None:
            self.root.position = tuple(-pose[:3, 3]) if self.follow.value else (0.0, 0.0, 0.0)

    def _update_images(self, t: float) -> None:
        ctx = self.ctx
        now = time.perf_counter()
        # The refresh period thins updates during playback only: a paused tab renders once per change,
        # and an update skipped then would never come.
        throttled = self.host.clock.playing and now - self._last_images < IMAGE_PERIOD_S
        if not self.images or ctx is None or ctx.source is None or throttled:
            return
        self._last_images = now
        for (key, role), handle in self.images.items():
            frame = ctx.source.frame(key, t, role=role)
            stamp = float(getattr(frame, "stamp", t))
            if self._image_stamps.get((key, role)) == stamp:
                continue
            self._image_stamps[(key, role)] = stamp
            handle.image = image_to_rgb(frame)

    def _imu_series(self, key: str) -> ImuSeries | None:
        """IMU arrays load in the background the first time (a long bag has many samples)."""
        if key in self._imu:
            return self._imu[key]
        if key not in self._imu_loading and self.ctx is not None and self.ctx.source is not None:
            self._imu_loading.add(key)
            source, generation = self.ctx.source, self._generation

            def load() -> None:
                try:
                    series = source.imu(key)
                except Exception:
                    series = None
                if generation == self._generation:  # still the sequence it was loaded for
                    self._imu[key] = series
                    self._mark()

            threading.Thread(target=load, daemon=True).start()
        return None

    def _update_imu(self, t: float) -> None:
        now = time.perf_counter()
        if self.imu_plot is None or (self.host.clock.playing and now - self._last_plot < PLOT_PERIOD_S):
            return
        series = self._imu_series(str(self.imu_sensor.value))
        if series is None:
            return
        self._last_plot = now
        lo, hi = np.searchsorted(series.stamps, [t - IMU_WINDOW_S, t])
        lo, hi = int(lo), max(int(hi), int(lo) + 2)
        values = series.angular_velocity if self.imu_signal.value == "gyro" else series.linear_acceleration
        xs = series.stamps[lo:hi] - t
        v = values[lo:hi]
        if len(xs) < 2:
            return
        self.imu_plot.data = (xs, v[:, 0], v[:, 1], v[:, 2])
        self.imu_plot.title = f"{self.imu_sensor.value} {self.imu_signal.value} (last {IMU_WINDOW_S:.0f} s)"
