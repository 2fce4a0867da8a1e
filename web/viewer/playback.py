"""Playback logic with no viser in it: the clock, per-frame downsampling, colouring, the pose
track of the platform and a frame-rate meter. The views call these; tests and bench/ time them."""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from pipeline.trajectory.core import Trajectory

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


def sensor_colour(key: str) -> tuple[int, int, int]:
    return SENSOR_COLOURS.get(key, (220, 220, 220))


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
    """Keeps at most `budget` valid points of a frame through a fixed random permutation per frame
    size: one gather, spatially uniform, and the same subset for every frame of a sensor (no
    flicker, and the permutation is built once per sensor, not per frame)."""

    seed: int = 0
    _perms: dict[int, np.ndarray] = field(default_factory=dict)

    def _perm(self, n: int) -> np.ndarray:
        perm = self._perms.get(n)
        if perm is None:
            perm = np.random.default_rng(self.seed + n).permutation(n).astype(np.intp)
            if len(self._perms) > 32:
                self._perms.clear()
            self._perms[n] = perm
        return perm

    def select(self, valid: np.ndarray, budget: int | None) -> np.ndarray:
        """Indices of at most `budget` points where `valid` is True."""
        if budget is None or int(np.count_nonzero(valid)) <= budget:
            return np.flatnonzero(valid)
        perm = self._perm(len(valid))
        return perm[valid[perm]][:budget]


def _field(points: np.ndarray, name: str, index: np.ndarray, default: float = 0.0) -> np.ndarray:
    """points[name][index] as float32; gathering field by field is several times faster than
    gathering whole structured records."""
    if points.dtype.names and name in points.dtype.names:
        return np.asarray(points[name][index], dtype=np.float32)
    return np.full(len(index), default, np.float32)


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
) -> CloudFrame:
    """Drop invalid returns, downsample to `budget`, transform to the scene frame."""
    points = points.reshape(-1)
    x, y, z = points["x"], points["y"], points["z"]
    valid = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & ((x != 0) | (y != 0) | (z != 0))
    keep = sampler.select(valid, budget)
    xyz = rigid_transform(x[keep], y[keep], z[keep], sensor_to_world)
    point_time = _field(points, "time", keep)
    # Per-point offsets come in seconds or nanoseconds depending on the driver.
    if len(point_time) and float(np.abs(point_time).max()) > 10.0:
        point_time = point_time * 1e-9
    return CloudFrame(
        sensor, stamp, xyz.astype(np.float32, copy=False), _field(points, "intensity", keep),
        (point_time + np.float32(stamp - t0)).astype(np.float32),
    )


def colour_frames(frames: list[CloudFrame], mode: ColourMode, sensor_key: str) -> np.ndarray:
    """Colours for the concatenation of `frames` (all from one sensor): (N, 3) uint8, or one (3,)
    colour in "sensor" mode."""
    n = sum(len(f.xyz) for f in frames)
    if mode == "sensor" or n == 0:
        # One colour for the whole cloud: viser takes a single (3,) colour, a third less to send.
        return np.array(sensor_colour(sensor_key), np.uint8)
    if mode == "intensity":
        return colour_scalar(np.concatenate([f.intensity for f in frames]))
    if mode == "height":
        return colour_scalar(np.concatenate([f.xyz[:, 2] for f in frames]))
    return colour_scalar(np.concatenate([f.time for f in frames]))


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
