"""Dense submaps: the solid-state lidar frames of one still period, in base_link, with a rough pose."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.mapping.config import SubmapConfig
from lidarbench.pipeline.mapping.denoise import voxel_mean
from lidarbench.pipeline.mapping.odometry import CloudFrame, Odometry, frame_xyz
from lidarbench.pipeline.mapping.still import StillPeriod
from lidarbench.pipeline.progress import Progress, silent


@dataclass
class Submap:
    period: StillPeriod
    rough_pose: np.ndarray  # 4x4 base_link -> odometry frame
    points: np.ndarray  # (N, 3) float64 in base_link
    frames: int
    raw_points: int
    travelled_m: float = 0.0  # odometry path length from the run's first frame to the period's middle


def rough_pose(odometry: Odometry, period: StillPeriod) -> np.ndarray:
    """The odometry pose in the middle of the period (the platform is still, so any sample would do)."""
    return odometry.interpolate(0.5 * (period.start + period.stop))


def _crop(xyz: np.ndarray, config: SubmapConfig) -> np.ndarray:
    r = np.linalg.norm(xyz, axis=1)
    return xyz[(r >= config.min_range) & (r <= config.max_range)]


def integrate_submaps(
    frames: Iterable[CloudFrame],
    periods: list[StillPeriod],
    odometry: Odometry,
    extrinsic: np.ndarray,
    config: SubmapConfig,
    progress: Progress | None = None,
) -> list[Submap]:
    """One submap per still period from time-ordered frames; `extrinsic` is the solid-state lidar's
    sensor->base_link transform. Periods with no frame give no submap."""
    progress = progress or silent()
    if not periods:
        return []
    chunks: list[list[np.ndarray]] = [[] for _ in periods]
    starts = np.array([p.start for p in periods])
    end = periods[-1].stop
    for frame in frames:
        t = float(frame.stamp)
        if t > end:
            break
        i = int(np.searchsorted(starts, t, side="right")) - 1
        if i < 0 or not periods[i].contains(t):
            continue
        if config.max_frames and len(chunks[i]) >= config.max_frames:
            continue
        xyz, _ = frame_xyz(frame.points)
        chunks[i].append(_crop(xyz, config))
        progress.update("submaps", (t - periods[0].start) / max(end - periods[0].start, 1e-9), f"period {i + 1}")
    submaps = []
    for period, parts in zip(periods, chunks, strict=True):
        if not parts:
            continue
        xyz = np.concatenate(parts)
        base = xyz @ extrinsic[:3, :3].T + extrinsic[:3, 3]
        mid = 0.5 * (period.start + period.stop)
        submaps.append(Submap(period, rough_pose(odometry, period), voxel_mean(base, config.voxel), len(parts),
                              len(xyz), odometry.travelled(mid)))  # fmt: skip
    progress.update("submaps", 1.0, f"{len(submaps)} submaps")
    return submaps
