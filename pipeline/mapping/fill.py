"""OS0 frames filling what the Avia never faced: deskewed, placed at the odometry pose corrected by
the nearest submap's GICP correction, refined by GICP against the map, only new space added."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from scipy.spatial import cKDTree

from pipeline.mapping.config import FillConfig, MergeConfig
from pipeline.mapping.merge import MergedMap, gicp
from pipeline.mapping.odometry import CloudFrame, Odometry, deskew, frame_xyz
from pipeline.progress import Progress, silent


def _correction_at(t: float, merged: MergedMap, mids: np.ndarray) -> np.ndarray:
    return merged.placements[int(np.argmin(np.abs(mids - t)))].correction


def fill_from_spinning(
    frames: Iterable[CloudFrame],
    odometry: Odometry,
    extrinsic: np.ndarray,
    merged: MergedMap,
    submap_mids: np.ndarray,
    config: FillConfig,
    merge_config: MergeConfig,
    progress: Progress | None = None,
) -> tuple[np.ndarray, int]:
    """(map points plus the added ones, number of OS0 frames used)."""
    progress = progress or silent()
    tree = cKDTree(merged.points)
    added: list[np.ndarray] = []
    used = 0
    total = len(odometry.stamps)
    for i, frame in enumerate(frames):
        if i % config.stride:
            continue
        k = int(np.argmin(np.abs(odometry.stamps - frame.stamp)))
        xyz, times = frame_xyz(frame.points)
        if k > 0:
            period = odometry.stamps[k] - odometry.stamps[k - 1]
            sensor_delta = (
                np.linalg.inv(extrinsic) @ np.linalg.inv(odometry.poses[k - 1]) @ odometry.poses[k] @ extrinsic
            )
            xyz = deskew(xyz, times, sensor_delta, max(period, 1e-3))
        base = xyz @ extrinsic[:3, :3].T + extrinsic[:3, 3]
        guess = _correction_at(float(frame.stamp), merged, submap_mids) @ odometry.poses[k]
        pose, _, _ = gicp(merged.points, base, guess, merge_config)
        world = base @ pose[:3, :3].T + pose[:3, 3]
        d, _ = tree.query(world, k=1, distance_upper_bound=config.min_gap, workers=-1)
        added.append(world[~np.isfinite(d)])
        used += 1
        progress.update("fill", i / max(total, 1), f"OS0 frame {i + 1}")
    progress.update("fill", 1.0, f"{used} OS0 frames")
    if not added:
        return merged.points, 0
    return np.concatenate([merged.points, *added]), used
