"""OS0 frames filling what the Avia never faced: deskewed, placed at the odometry pose corrected by the
nearest submap's GICP correction, refined by VGICP against an incremental voxel map of everything placed
so far, and only points in new space (farther than min_gap from the Avia map) added, so the Avia's
denser, averaged surfaces stay as they are."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from scipy.spatial import cKDTree

from pipeline.mapping.config import FillConfig, MergeConfig
from pipeline.mapping.merge import MergedMap
from pipeline.mapping.odometry import CloudFrame, Odometry, deskew, frame_xyz
from pipeline.progress import Progress, silent


def _correction_at(t: float, merged: MergedMap, mids: np.ndarray) -> np.ndarray:
    """The GICP correction of the merged submap nearest in time (left-out submaps have none to trust)."""
    good = [i for i, p in enumerate(merged.placements) if p.merged]
    return merged.placements[min(good, key=lambda i: abs(mids[i] - t))].correction


def _deskewed_base(frame: CloudFrame, odometry: Odometry, k: int, extrinsic: np.ndarray) -> np.ndarray:
    xyz, times = frame_xyz(frame.points)
    if k > 0:
        period = max(float(odometry.stamps[k] - odometry.stamps[k - 1]), 1e-3)
        motion = np.linalg.inv(odometry.poses[k - 1]) @ odometry.poses[k]
        xyz = deskew(xyz, times, np.linalg.inv(extrinsic) @ motion @ extrinsic, period)
    return xyz @ extrinsic[:3, :3].T + extrinsic[:3, 3]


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
    import small_gicp

    progress = progress or silent()
    threads = merge_config.num_threads
    tree = cKDTree(merged.points)
    target, _ = small_gicp.preprocess_points(merged.points, merge_config.fine_resolution, num_threads=threads)
    voxels = small_gicp.GaussianVoxelMap(config.voxel_resolution)
    voxels.set_lru(horizon=1 << 30, clear_cycle=1 << 30)  # keep every voxel: this is a map, not odometry
    voxels.insert(target)
    added: list[np.ndarray] = []
    used = 0
    total = len(odometry.stamps)
    for i, frame in enumerate(frames):
        if i % config.stride:
            continue
        k = int(np.argmin(np.abs(odometry.stamps - frame.stamp)))
        base = _deskewed_base(frame, odometry, k, extrinsic)
        source, _ = small_gicp.preprocess_points(base, config.source_resolution, num_threads=threads)
        guess = _correction_at(float(frame.stamp), merged, submap_mids) @ odometry.poses[k]
        result = small_gicp.align(voxels, source, guess, max_correspondence_distance=merge_config.fine_max_distance,
                                  num_threads=threads, max_iterations=merge_config.max_iterations)  # fmt: skip
        pose = np.asarray(result.T_target_source)
        voxels.insert(source, pose)
        world = base @ pose[:3, :3].T + pose[:3, 3]
        d, _ = tree.query(world, k=1, distance_upper_bound=config.min_gap, workers=-1)
        added.append(world[~np.isfinite(d)])
        used += 1
        progress.update("fill", i / max(total, 1), f"OS0 frame {i + 1}/{total}")
    progress.update("fill", 1.0, f"{used} OS0 frames")
    if not added:
        return merged.points, 0
    return np.concatenate([merged.points, *added]), used
