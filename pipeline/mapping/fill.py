"""OS0 frames filling what the Avia never faced: deskewed, placed at the odometry pose corrected by the
nearest submap's GICP correction, refined by VGICP against an incremental voxel map of everything placed
so far, and only points in new space (farther than min_gap from the Avia map) added, so the Avia's
denser, averaged surfaces stay as they are. A frame whose registration disagrees with its prior or matched
too little is left out, and added points survive only where several kept frames agree."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.mapping.config import FillConfig, MergeConfig
from lidarbench.pipeline.mapping.merge import MergedMap
from lidarbench.pipeline.mapping.odometry import CloudFrame, Odometry, deskew, frame_xyz
from lidarbench.pipeline.progress import Progress, silent
from scipy.spatial import cKDTree


def _correction_at(t: float, merged: MergedMap, mids: np.ndarray) -> np.ndarray:
    """The GICP correction of the merged submap nearest in time (left-out submaps have none to trust)."""
    good = [i for i, p in enumerate(merged.placements) if p.merged]
    return merged.placements[min(good, key=lambda i: abs(mids[i] - t))].correction


@dataclass(frozen=True)
class FillCheck:
    """How one OS0 frame's registration compares with its prior."""

    inlier_fraction: float
    correction_m: float
    correction_deg: float

    def accepted(self, config: FillConfig) -> bool:
        return (
            self.inlier_fraction >= config.min_inlier_fraction
            and self.correction_m <= config.max_correction_m
            and self.correction_deg <= config.max_correction_deg
        )


def check_registration(guess: np.ndarray, pose: np.ndarray, inliers: int, source_size: int) -> FillCheck:
    delta = np.linalg.inv(guess) @ pose
    cos = np.clip((np.trace(delta[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return FillCheck(
        inliers / max(source_size, 1), float(np.linalg.norm(delta[:3, 3])), float(np.degrees(np.arccos(cos)))
    )


def consensus(chunks: list[np.ndarray], voxel: float, min_views: int) -> np.ndarray:
    """Points of `chunks` (one per frame) in voxels that at least `min_views` chunks reach."""
    if not chunks:
        return np.empty((0, 3))
    points = np.concatenate(chunks)
    if min_views <= 1 or len(points) == 0:
        return points
    import pandas as pd

    # one packed int64 key per voxel and pandas' hash tables: row-wise np.unique(axis=0) and np.isin over
    # structured views took 27 s of a 10 s twin's 240 s map build
    cells = np.floor(points / voxel).astype(np.int64)
    low = cells.min(axis=0)
    span = cells.max(axis=0) - low + 1
    own = ((cells[:, 0] - low[0]) * span[1] + (cells[:, 1] - low[1])) * span[2] + (cells[:, 2] - low[2])
    bounds = np.cumsum([0] + [len(c) for c in chunks])
    per_chunk = np.concatenate([pd.unique(own[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True)])
    views = pd.Series(per_chunk).value_counts()
    good = views.index[views.to_numpy() >= min_views]
    if len(good) == 0:
        return np.empty((0, 3))
    return points[pd.Index(good).get_indexer(own) >= 0]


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
    used = rejected = 0
    correction: np.ndarray | None = None
    total = len(odometry.stamps)
    for i, frame in enumerate(frames):
        if i % config.stride:
            continue
        k = int(np.argmin(np.abs(odometry.stamps - frame.stamp)))
        base = _deskewed_base(frame, odometry, k, extrinsic)
        source, _ = small_gicp.preprocess_points(base, config.source_resolution, num_threads=threads)
        # the prior is the odometry increment since the last kept frame, so the check below measures
        # how far VGICP moved the frame from what the odometry says, not the odometry's accumulated drift
        if correction is None:
            correction = _correction_at(float(frame.stamp), merged, submap_mids)
        guess = correction @ odometry.poses[k]
        result = small_gicp.align(voxels, source, guess, max_correspondence_distance=merge_config.fine_max_distance,
                                  num_threads=threads, max_iterations=merge_config.max_iterations)  # fmt: skip
        pose = np.asarray(result.T_target_source)
        check = check_registration(guess, pose, int(result.num_inliers), source.size())
        if not check.accepted(config):
            progress.log(f"fill: frame {i} left out ({check})")
            rejected += 1
            continue
        correction = pose @ np.linalg.inv(odometry.poses[k])
        voxels.insert(source, pose)
        world = base @ pose[:3, :3].T + pose[:3, 3]
        d, _ = tree.query(world, k=1, distance_upper_bound=config.min_gap, workers=-1)
        added.append(world[~np.isfinite(d)])
        used += 1
        progress.update("fill", i / max(total, 1), f"OS0 frame {i + 1}/{total}, {rejected} left out")
    progress.update("fill", 1.0, f"{used} OS0 frames, {rejected} left out (registration off its prior)")
    extra = consensus(added, config.consensus_voxel, config.min_views)
    if len(extra) == 0:
        return merged.points, used
    return np.concatenate([merged.points, extra]), used
