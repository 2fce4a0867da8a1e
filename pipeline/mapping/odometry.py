"""Rough platform poses from KISS-ICP on the spinning lidar, deskewed with the per-point times."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from lidarbench.pipeline.errors import MappingError
from lidarbench.pipeline.geometry import invert
from lidarbench.pipeline.mapping.config import OdometryConfig
from lidarbench.pipeline.progress import Progress, silent
from scipy.ndimage import median_filter
from scipy.spatial.transform import Rotation


class CloudFrame(Protocol):
    """What the mapping stages need of a lidar frame (pipeline.bags frames satisfy it)."""

    stamp: float
    points: np.ndarray  # structured: x, y, z and a per-point 'time' offset from stamp in seconds


@dataclass(frozen=True)
class Odometry:
    """Poses of base_link at each spinning-lidar frame stamp, in the frame of base_link at the first one."""

    stamps: np.ndarray  # (N,)
    poses: np.ndarray  # (N, 4, 4)

    def velocities(self, span_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        """Linear (m/s) and angular (rad/s) speed per frame, from the poses about `span_s` apart around
        it: a long baseline, because scan-to-map jitter of a few mm per frame is a large speed at 10 Hz."""
        n = len(self.stamps)
        if n < 2:
            return np.zeros(n), np.zeros(n)
        a = np.clip(np.searchsorted(self.stamps, self.stamps - span_s / 2), 0, n - 1)
        b = np.clip(np.searchsorted(self.stamps, self.stamps + span_s / 2, side="right") - 1, 0, n - 1)
        b = np.where(b == a, np.minimum(a + 1, n - 1), b)
        a = np.where(b == a, np.maximum(b - 1, 0), a)
        dt = np.maximum(self.stamps[b] - self.stamps[a], 1e-9)
        lin = np.linalg.norm(self.poses[b, :3, 3] - self.poses[a, :3, 3], axis=1) / dt
        rel = np.einsum("nji,njk->nik", self.poses[a, :3, :3], self.poses[b, :3, :3])
        ang = np.linalg.norm(Rotation.from_matrix(rel).as_rotvec(), axis=1) / dt
        return lin, ang

    def robust_speed(self, span_s: float = 1.0, median_frames: int = 5) -> np.ndarray:
        """Translational speed (m/s) per frame from positions median-filtered over `median_frames`: scan-to-map
        odometry of a still platform jumps by several cm from frame to frame along a corridor (up to 0.28 m/s
        over 0.6 s on a 25 s corridor twin, seed 7), while a pushed cart moves at >= 0.5 m/s."""
        n = len(self.stamps)
        if n < 2:
            return np.zeros(n)
        positions = median_filter(self.poses[:, :3, 3], size=(min(median_frames, n), 1), mode="nearest")
        a = np.clip(np.searchsorted(self.stamps, self.stamps - span_s / 2), 0, n - 1)
        b = np.clip(np.searchsorted(self.stamps, self.stamps + span_s / 2, side="right") - 1, 0, n - 1)
        b = np.where(b == a, np.minimum(a + 1, n - 1), b)
        a = np.where(b == a, np.maximum(b - 1, 0), a)
        return np.linalg.norm(positions[b] - positions[a], axis=1) / np.maximum(self.stamps[b] - self.stamps[a], 1e-9)

    def travelled(self, t: float) -> float:
        """Path length (m) from the first frame to time t, along the frame positions (clamped at the ends)."""
        if len(self.stamps) < 2:
            return 0.0
        steps = np.linalg.norm(np.diff(self.poses[:, :3, 3], axis=0), axis=1)
        return float(np.interp(t, self.stamps, np.concatenate([[0.0], np.cumsum(steps)])))

    def interpolate(self, t: float) -> np.ndarray:
        """The pose at time t (linear in translation, slerp in rotation; clamped at the ends)."""
        i = int(np.clip(np.searchsorted(self.stamps, t), 1, len(self.stamps) - 1)) if len(self.stamps) > 1 else 0
        if len(self.stamps) == 1:
            return self.poses[0].copy()
        t0, t1 = self.stamps[i - 1], self.stamps[i]
        s = float(np.clip((t - t0) / max(t1 - t0, 1e-12), 0.0, 1.0))
        return _blend(self.poses[i - 1], self.poses[i], s)


def _blend(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    delta = invert(a) @ b
    step = np.eye(4)
    step[:3, :3] = Rotation.from_rotvec(s * Rotation.from_matrix(delta[:3, :3]).as_rotvec()).as_matrix()
    step[:3, 3] = s * delta[:3, 3]
    return a @ step


def deskew(xyz: np.ndarray, times: np.ndarray, delta: np.ndarray, period: float) -> np.ndarray:
    """Points measured at `times` (s after the stamp) expressed in the sensor frame at the stamp,
    assuming the constant motion `delta` (sensor pose change over one `period`)."""
    from lidarbench.pipeline.ndt.sequence import deskew_points

    rotvec = Rotation.from_matrix(delta[:3, :3]).as_rotvec()
    if not np.any(rotvec) and not np.any(delta[:3, 3]):
        return xyz
    return deskew_points(xyz, times, np.concatenate([delta[:3, 3], rotvec]) / period)


def frame_xyz(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float64 coordinates and (N,) float64 time offsets, without non-finite or zero returns."""
    from lidarbench.pipeline.mapping.kernels import finite_returns

    names = points.dtype.names or ()
    times = points["time"] if "time" in names else np.zeros(len(points))
    return finite_returns(points["x"], points["y"], points["z"], times)


class SpinningOdometry:
    """Frame-by-frame KISS-ICP (in-process) with our deskew; poses of the lidar sensor frame."""

    def __init__(self, config: OdometryConfig) -> None:
        from kiss_icp.config.config import (
            AdaptiveThresholdConfig,
            DataConfig,
            MappingConfig,
            RegistrationConfig,
        )
        from kiss_icp.config.parser import KISSConfig
        from kiss_icp.kiss_icp import KissICP

        voxel = config.voxel_size if config.voxel_size else config.max_range / 100.0
        kiss_config = KISSConfig(
            data=DataConfig(max_range=config.max_range, min_range=config.min_range, deskew=False),
            mapping=MappingConfig(voxel_size=voxel, max_points_per_voxel=config.max_points_per_voxel),
            registration=RegistrationConfig(
                max_num_threads=config.num_threads,
                max_num_iterations=config.max_iterations,
                convergence_criterion=config.convergence,
            ),
            adaptive_threshold=AdaptiveThresholdConfig(
                fixed_threshold=config.fixed_threshold, initial_threshold=config.initial_threshold
            ),
        )
        self._kiss = KissICP(kiss_config)
        self._deskew = config.deskew
        self._last_stamp: float | None = None
        self._period = 0.1

    def step(self, stamp: float, xyz: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Register one frame; returns (sensor pose 4x4, deskewed points)."""
        if self._last_stamp is not None and stamp > self._last_stamp:
            self._period = stamp - self._last_stamp
        if self._deskew and self._last_stamp is not None:
            xyz = deskew(xyz, times, self._kiss.last_delta, self._period)
        self._last_stamp = stamp
        self._kiss.register_frame(xyz, times)
        return self._kiss.last_pose.copy(), xyz


def run_odometry(
    frames: Iterable[CloudFrame],
    extrinsic: np.ndarray,
    config: OdometryConfig,
    progress: Progress | None = None,
    total: int | None = None,
) -> Odometry:
    """Base_link poses at every frame; `extrinsic` is the spinning lidar's sensor->base_link transform."""
    progress = progress or silent()
    odometry = SpinningOdometry(config)
    stamps: list[float] = []
    poses: list[np.ndarray] = []
    skipped: list[float] = []
    inverse = invert(extrinsic)
    stride = max(config.frame_stride, 1)
    for i, frame in enumerate(frames):
        if i % stride and (total is None or i != total - 1):
            skipped.append(float(frame.stamp))
            continue
        xyz, times = frame_xyz(frame.points)
        if len(xyz) < 100:
            continue
        pose, _ = odometry.step(float(frame.stamp), xyz, times)
        stamps.append(float(frame.stamp))
        poses.append(extrinsic @ pose @ inverse)
        if i % 10 == 0:
            fraction = (i + 1) / total if total else 0.0
            progress.update("odometry", fraction, f"frame {i + 1}" + (f"/{total}" if total else ""))
    if not stamps:
        raise MappingError("no usable spinning-lidar frames for odometry")
    progress.update("odometry", 1.0, f"{len(stamps)} frames" + (f", {len(skipped)} interpolated" if skipped else ""))
    return _with_interpolated(Odometry(np.array(stamps), np.array(poses)), skipped)


def _with_interpolated(odometry: Odometry, stamps: list[float]) -> Odometry:
    """`odometry` with poses at `stamps` too, interpolated between the registered frames around each."""
    if not stamps:
        return odometry
    extra = np.array(stamps)
    every = np.concatenate([odometry.stamps, extra])
    order = np.argsort(every, kind="stable")
    poses = np.concatenate([odometry.poses, np.array([odometry.interpolate(t) for t in extra])])
    return Odometry(every[order], poses[order])
