"""Playback logic with no viser in it: the clock, per-frame downsampling, colouring, the pose
track of the platform and a frame-rate meter. The views call these; tests and bench/ time them."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from lidarbench.pipeline.bags.layouts import NORMALISED_DTYPE
from lidarbench.pipeline.trajectory.core import Trajectory
from scipy.spatial.transform import Rotation, Slerp

ColourMode = Literal["sensor", "intensity", "height", "time"]
COLOUR_MODES: tuple[ColourMode, ...] = ("sensor", "intensity", "height", "time")

# One colour per sensor key, chosen to stay apart on a dark background.
SENSOR_COLOURS: dict[str, tuple[int, int, int]] = {
    "OS0": (255, 120, 40),
    "OS1": (60, 180, 255),
    "Velo": (120, 230, 90),
    "Avia": (240, 80, 200),
    "Hori": (250, 220, 60),
    "L515": (170, 120, 255),
    "T265": (200, 200, 200),
}
DEFAULT_POINT_BUDGET = 60_000


# Further colours, for layers that are not TIERS sensors (a generic bag's topics).
EXTRA_COLOURS: tuple[tuple[int, int, int], ...] = (
    (255, 99, 71), (65, 160, 255), (120, 220, 100), (230, 110, 230), (255, 200, 60), (80, 220, 220),
    (250, 150, 40), (170, 140, 255), (255, 160, 190), (160, 210, 60), (0, 200, 160), (220, 220, 220),
)


def sensor_colour(key: str) -> tuple[int, int, int]:
    if key in SENSOR_COLOURS:
        return SENSOR_COLOURS[key]
    # A stable choice per name (the same topic keeps its colour from one run to the next).
    return EXTRA_COLOURS[sum(key.encode()) % len(EXTRA_COLOURS)]


def _turbo_lut() -> np.ndarray:
    # A compact approximation of a perceptual rainbow: anchors interpolated to 256 entries.
    anchors = np.array(
        [[48, 18, 59], [70, 107, 227], [40, 188, 235], [50, 241, 152], [164, 252, 60],
         [238, 207, 58], [251, 128, 34], [209, 47, 5], [122, 4, 3]], dtype=np.float64
    )
    x = np.linspace(0, 1, len(anchors))
    xs = np.linspace(0, 1, 256)
    return np.stack([np.interp(xs, x, anchors[:, c]) for c in range(3)], axis=1).astype(np.uint8)


LUT = _turbo_lut()


def colour_scalar(values: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """Map scalars to (N, 3) uint8 through the LUT; the range defaults to the 2nd..98th percentile
    so that a few outliers do not flatten the rest."""
    if len(values) == 0:
        return np.zeros((0, 3), np.uint8)
    v = np.asarray(values, dtype=np.float32)
    if lo is None or hi is None:
        lo_p, hi_p = np.percentile(v, [2, 98])
        lo = float(lo_p) if lo is None else lo
        hi = float(hi_p) if hi is None else hi
    scale = 255.0 / max(hi - lo, 1e-9)
    idx = np.clip((v - lo) * scale, 0, 255).astype(np.uint8)
    return LUT[idx]


def scalar_range(values: np.ndarray) -> tuple[float, float]:
    """The 2nd..98th percentile of the values (what colour_scalar maps by default)."""
    if len(values) == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(np.asarray(values, dtype=np.float32), [2, 98])
    return float(lo), float(max(hi, lo + 1e-6))


def colour_bar_html(lo: float, hi: float, label: str, unit: str = "", digits: int = 2) -> str:
    """A horizontal colour bar of the LUT with its end values, for a GUI HTML element."""
    stops = ", ".join(f"rgb({r},{g},{b}) {i * 100 / 8:.0f}%" for i, (r, g, b) in enumerate(LUT[::32][:8].tolist()))
    stops += f", rgb({LUT[-1][0]},{LUT[-1][1]},{LUT[-1][2]}) 100%"
    return (f"<div style='font-size:0.8em;margin:2px 0'>{label}"
            f"<div style='height:10px;border-radius:2px;background:linear-gradient(to right, {stops})'></div>"
            f"<div style='display:flex;justify-content:space-between;white-space:nowrap'>"
            f"<span>{lo:.{digits}f}{unit}</span><span>{(lo + hi) / 2:.{digits}f}{unit}</span>"
            f"<span>{hi:.{digits}f}{unit}</span></div></div>")


PathColour = Literal["time", "speed"]


def path_values(stamps: np.ndarray, positions: np.ndarray, mode: PathColour) -> np.ndarray:
    """Per-pose scalar of a trajectory: seconds since its start, or speed (m/s)."""
    if mode == "time":
        return stamps - stamps[0] if len(stamps) else stamps
    if len(stamps) < 2:
        return np.zeros(len(stamps))
    dt = np.maximum(np.diff(stamps), 1e-6)
    v = np.linalg.norm(np.diff(positions, axis=0), axis=1) / dt
    # Speeds at poses: the mean of the two steps around each (ends: their one step).
    return np.concatenate([[v[0]], (v[:-1] + v[1:]) / 2, [v[-1]]])


def segment_colours(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(N-1, 2, 3) uint8 colours for the segments of a polyline with N per-vertex values."""
    c = colour_scalar(values, lo, hi)
    if len(c) < 2:
        return np.zeros((1, 2, 3), np.uint8) + 255
    return np.stack([c[:-1], c[1:]], axis=1)


@dataclass
class CloudFrame:
    """One lidar frame after the viewer's preparation: world (scene) coordinates, attributes."""

    sensor: str
    stamp: float
    xyz: np.ndarray  # (N, 3) float32, scene frame
    intensity: np.ndarray  # (N,) float32
    time: np.ndarray  # (N,) float32, absolute seconds relative to the sequence start


@dataclass
class Downsampler:
    """Keeps at most `budget` valid points of a frame: the first valid ones in a fixed random
    permutation per frame size. Spatially uniform, the same subset for every frame of a sensor
    (no flicker), and the permutation is built once per sensor, not per frame.

    Only a prefix of the permutation is read, in index order: the coordinates are strided views
    into a message that is not in cache, so reading a third of the frame front to back is what
    keeps a 262k-point OS0-128 frame shown at 60k points cheap."""

    seed: int = 0
    _perms: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    _prefixes: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    _lengths: dict[tuple[int, int], int] = field(default_factory=dict)

    def _perm(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(permutation, rank of each index in it)."""
        item = self._perms.get(n)
        if item is None:
            perm = np.random.default_rng(self.seed + n).permutation(n).astype(np.intp)
            rank = np.empty(n, np.intp)
            rank[perm] = np.arange(n)
            if len(self._perms) > 32:
                self._perms.clear()
                self._prefixes.clear()
            item = self._perms[n] = (perm, rank)
        return item

    def _prefix(self, n: int, m: int) -> np.ndarray:
        """The first m indices of the permutation, ascending."""
        prefix = self._prefixes.get((n, m))
        if prefix is None:
            prefix = np.sort(self._perm(n)[0][:m])
            if len(self._prefixes) > 64:
                self._prefixes.clear()
            self._prefixes[(n, m)] = prefix
        return prefix

    def pick(self, n: int, budget: int | None,
             valid_at: Callable[[np.ndarray | None], np.ndarray]) -> tuple[np.ndarray | None, np.ndarray]:
        """(idx, pos): the candidates looked at last (None: all n points) and the positions in them
        of the at most `budget` valid points kept, both ascending. valid_at(idx) is the validity
        of the points idx (all points for None), so that only those are ever read."""
        if budget is None or budget >= n:
            return None, np.flatnonzero(valid_at(None))
        # Start from the prefix length that sufficed for this sensor's last frame.
        m = self._lengths.get((n, budget), min(n, budget + budget // 16 + 64))
        while True:
            idx = self._prefix(n, m)
            pos = np.flatnonzero(valid_at(idx))
            if len(pos) >= budget or m == n:
                break
            # Too many invalid returns in the prefix: look further, sized by the valid share seen.
            m = min(n, int(m * budget / max(len(pos), 1) * 1.05) + 64)
        # Next frame: the prefix this one's valid share says is enough (it shrinks as well as grows).
        self._lengths[(n, budget)] = min(n, int(m * budget / max(len(pos), 1) * 1.05) + 64)
        if len(pos) > budget:  # the first `budget` in permutation order, still ascending
            ranks = self._perm(n)[1][idx[pos]]
            pos = pos[ranks <= np.partition(ranks, budget - 1)[budget - 1]]
        return idx, pos

    def select(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, budget: int | None) -> np.ndarray:
        """Indices, ascending, of at most `budget` valid returns (finite, not all zero)."""

        def valid_at(idx: np.ndarray | None) -> np.ndarray:
            return _valid(x, y, z) if idx is None else _valid(x[idx], y[idx], z[idx])

        idx, pos = self.pick(len(x), budget, valid_at)
        return pos if idx is None else idx[pos]


def _valid(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    return np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & ((x != 0) | (y != 0) | (z != 0))


def _field(points: np.ndarray, name: str, index: np.ndarray, default: float = 0.0) -> np.ndarray:
    """points[name][index] as float32; gathering field by field is several times faster than
    gathering whole structured records."""
    if points.dtype.names and name in points.dtype.names:
        return np.asarray(points[name][index], dtype=np.float32)
    return np.full(len(index), default, np.float32)


def gather_rows(points: np.ndarray, index: np.ndarray | None) -> np.ndarray:
    """points[index] for a structured array, whole records copied as opaque bytes. numpy's own
    gather of a padded dtype (every driver layout has padding) goes field by field per record,
    tens of times slower; this is one pass over the (uncached) message."""
    if index is None:  # all of them: field reads want aligned memory
        return points if points.flags.aligned else points.copy()
    item = points.dtype.itemsize
    if points.strides != (item,):
        return points[index]
    return np.take(points.view(np.dtype((np.void, item))), index).view(points.dtype)


def rigid_transform(x: np.ndarray, y: np.ndarray, z: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(N, 3) float32 of m applied to the points, written out per row of m: a (N,3)@(3,3) BLAS
    call costs tens of ms on a busy machine (thread start-up), this stays at about a millisecond."""
    x, y, z = (np.asarray(v, dtype=np.float32) for v in (x, y, z))
    out = np.empty((len(x), 3), np.float32)
    r = m[:3, :3].astype(np.float32)
    t = m[:3, 3].astype(np.float32)
    for i in range(3):
        out[:, i] = x * r[i, 0] + y * r[i, 1] + z * r[i, 2] + t[i]
    return out


def prepare_cloud(
    points: np.ndarray,
    sensor: str,
    stamp: float,
    sensor_to_world: np.ndarray,
    budget: int | None,
    sampler: Downsampler,
    t0: float = 0.0,
    stamp_ns: int | None = None,
) -> CloudFrame:
    """Drop invalid returns, downsample to `budget`, transform to the scene frame.

    `points` is the bags' NORMALISED_DTYPE, or a driver's own layout (with its header stamp in
    `stamp_ns`): then only the kept points are normalised, which is the cheap way round for a
    262k-point OS0-128 frame shown at a 60k budget."""
    points = points.reshape(-1)
    ns = int(round(stamp * 1e9)) if stamp_ns is None else int(stamp_ns)
    if points.dtype != NORMALISED_DTYPE and (budget is None or budget >= len(points)):
        from lidarbench.pipeline.bags.decode import normalise

        # Every point is shown: one normalised copy, as the reader makes it, is the cheap way.
        points = normalise(gather_rows(points, None), ns)[0]
    if points.dtype == NORMALISED_DTYPE:
        x, y, z = points["x"], points["y"], points["z"]
        keep = sampler.select(x, y, z, budget)
        xyz = rigid_transform(x[keep], y[keep], z[keep], sensor_to_world)
        intensity, point_time = _field(points, "intensity", keep), _field(points, "time", keep)
    else:
        from lidarbench.pipeline.bags.decode import normalise

        # The candidates' records are copied out of the message once; the rest works on that copy.
        rows: dict[str, np.ndarray] = {}

        def valid_at(idx: np.ndarray | None) -> np.ndarray:
            rows["r"] = sub = gather_rows(points, idx)
            return _valid(sub["x"], sub["y"], sub["z"])

        _, pos = sampler.pick(len(points), budget, valid_at)
        kept, _, _ = normalise(gather_rows(rows["r"], pos), ns)
        xyz = rigid_transform(kept["x"], kept["y"], kept["z"], sensor_to_world)
        intensity, point_time = kept["intensity"], kept["time"]
    # Per-point offsets come in seconds or nanoseconds depending on the driver.
    if len(point_time) and float(np.abs(point_time).max()) > 10.0:
        point_time = point_time * 1e-9
    return CloudFrame(
        sensor, stamp, xyz.astype(np.float32, copy=False), np.asarray(intensity, np.float32),
        (point_time + np.float32(stamp - t0)).astype(np.float32),
    )


def frame_values(frames: list[CloudFrame], mode: ColourMode) -> np.ndarray:
    """The scalar a colour mode maps, for the concatenation of `frames`."""
    if mode == "intensity":
        return np.concatenate([f.intensity for f in frames]) if frames else np.zeros(0, np.float32)
    if mode == "height":
        return np.concatenate([f.xyz[:, 2] for f in frames]) if frames else np.zeros(0, np.float32)
    return np.concatenate([f.time for f in frames]) if frames else np.zeros(0, np.float32)


def colour_frames(frames: list[CloudFrame], mode: ColourMode, sensor_key: str,
                  value_range: tuple[float, float] | None = None) -> np.ndarray:
    """Colours for the concatenation of `frames` (all from one sensor): (N, 3) uint8, or one (3,)
    colour in "sensor" mode. `value_range` (lo, hi) fixes the mapping (the colour bar shows it);
    by default the frames' own 2nd..98th percentile."""
    n = sum(len(f.xyz) for f in frames)
    if mode == "sensor" or n == 0:
        # One colour for the whole cloud: viser takes a single (3,) colour, a third less to send.
        return np.array(sensor_colour(sensor_key), np.uint8)
    lo, hi = value_range if value_range is not None else (None, None)
    return colour_scalar(frame_values(frames, mode), lo, hi)


def precision_for(xyz: np.ndarray) -> Literal["float16", "float32"]:
    """float16 keeps ~1.5 cm steps up to 32 m; beyond 60 m from the origin send float32."""
    if len(xyz) == 0:
        return "float16"
    return "float16" if float(np.abs(xyz).max()) < 60.0 else "float32"


class PoseTrack:
    """The platform pose over time: linear in position, slerp in rotation, clamped at the ends."""

    def __init__(self, trajectory: Trajectory, origin: np.ndarray | None = None) -> None:
        order = np.argsort(trajectory.stamps, kind="stable")
        stamps = trajectory.stamps[order]
        unique = np.concatenate([[True], np.diff(stamps) > 0])
        self.stamps = stamps[unique]
        self.origin = trajectory.positions[order][unique][0].copy() if origin is None else origin
        self.positions = trajectory.positions[order][unique] - self.origin
        quats = trajectory.quaternions[order][unique]
        if not trajectory.has_orientation:
            quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(quats), 1))
        self._rot = Rotation.from_quat(quats)
        self._slerp = Slerp(self.stamps, self._rot) if len(self.stamps) > 1 else None

    def pose(self, t: float) -> np.ndarray:
        """4x4 base_link -> scene at time t (absolute seconds)."""
        tc = float(np.clip(t, self.stamps[0], self.stamps[-1]))
        m = np.eye(4)
        m[:3, 3] = [np.interp(tc, self.stamps, self.positions[:, i]) for i in range(3)]
        m[:3, :3] = (self._slerp([tc])[0] if self._slerp else self._rot[0]).as_matrix()
        return m

    def trail(self, t: float, max_points: int = 2000) -> np.ndarray:
        """Positions up to time t, thinned to at most max_points."""
        end = int(np.searchsorted(self.stamps, t, side="right"))
        pts = self.positions[: max(end, 1)]
        step = max(1, len(pts) // max_points)
        return np.concatenate([pts[::step], self.pose(t)[None, :3, 3]])


def identity_track(start: float, end: float) -> PoseTrack:
    """A platform that stays at the origin (no ground truth for the sequence)."""
    stamps = np.array([start, max(end, start + 1e-3)])
    return PoseTrack(Trajectory(stamps, np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1))), np.zeros(3))


def polyline_segments(points: np.ndarray) -> np.ndarray:
    """(N, 3) polyline -> (N-1, 2, 3) segments for viser line segments."""
    if len(points) < 2:
        points = np.repeat(points[:1], 2, axis=0) if len(points) else np.zeros((2, 3))
    return np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)


@dataclass
class Clock:
    """Sequence time of one viewer tab."""

    start: float
    end: float
    t: float = 0.0
    playing: bool = False
    speed: float = 1.0
    loop: bool = True

    def __post_init__(self) -> None:
        self.t = min(max(self.t, self.start), self.end) if self.t else self.start

    def advance(self, wall_dt: float) -> bool:
        """Move time forward by wall_dt * speed when playing; True when time changed."""
        if not self.playing or self.end <= self.start:
            return False
        t = self.t + wall_dt * self.speed
        if t > self.end:
            if self.loop:
                t = self.start + (t - self.end) % max(self.end - self.start, 1e-9)
            else:
                t, self.playing = self.end, False
        self.t = t
        return True

    def seek(self, t: float) -> None:
        self.t = min(max(t, self.start), self.end)


def step_stamp(stamps: np.ndarray, t: float, direction: int) -> float:
    """The next (direction=+1) or previous (-1) frame stamp from t."""
    if len(stamps) == 0:
        return t
    if direction > 0:
        i = int(np.searchsorted(stamps, t + 1e-6, side="right"))
        return float(stamps[min(i, len(stamps) - 1)])
    i = int(np.searchsorted(stamps, t - 1e-6, side="left")) - 1
    return float(stamps[max(i, 0)])


def frames_window(stamps: np.ndarray, t: float, count: int) -> np.ndarray:
    """Stamps of the last `count` frames at or before t (the first frame if t is before it)."""
    if len(stamps) == 0:
        return stamps
    end = max(int(np.searchsorted(stamps, t + 1e-9, side="right")), 1)
    return stamps[max(0, end - count) : end]


class FpsMeter:
    """Updates per second over a sliding window of the last few seconds."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._times: deque[float] = deque()

    def tick(self, now: float | None = None) -> None:
        now = time.perf_counter() if now is None else now
        self._times.append(now)
        while self._times and now - self._times[0] > self.window_s:
            self._times.popleft()

    @property
    def fps(self) -> float:
        if len(self._times) < 2:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0
