"""OS0 frames filling what the Avia never faced: deskewed, placed at the odometry pose corrected by the
nearest submap's GICP correction, refined by VGICP against an incremental voxel map of everything placed
so far, and only points in new space (farther than min_gap from the Avia map) added, so the Avia's
denser, averaged surfaces stay as they are. Every `stride`-th frame is registered (a keyframe); the frames
after it take its correction (the odometry is mm-exact over a few frames), so the map holds every frame's
returns. A keyframe whose registration disagrees with its prior, matched too little, or whose points lie off
the Avia surfaces it overlaps is left out with its frames; added points survive only where several
independently registered keyframes agree, and where no keyframe's beams passed through them (carve.py:
people, swaying plants)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from lidarbench.pipeline.mapping.carve import RangeImage
from lidarbench.pipeline.mapping.config import FillConfig, MergeConfig
from lidarbench.pipeline.mapping.denoise import voxel_mean
from lidarbench.pipeline.mapping.kernels import PointGrid, transform
from lidarbench.pipeline.mapping.merge import MergedMap
from lidarbench.pipeline.mapping.odometry import CloudFrame, Odometry, deskew, frame_xyz
from lidarbench.pipeline.progress import Progress, silent
from scipy.spatial import cKDTree


class FrameSource(Protocol):
    """The spinning lidar's frames by index (a list, or a bag read on demand: only the frames the fill uses are
    decoded, a fifth of them at stride 5)."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> CloudFrame: ...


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
    # keyframe points within residual_overlap_m of the Avia map (the one trusted surface: a residual against
    # earlier OS0 keyframes let a chain of misregistered keyframes vouch for each other, corridor map mean 462 mm)
    overlap: int = 0
    residual_m: float = 0.0  # their median distance to it

    def accepted(self, config: FillConfig) -> bool:
        """VGICP near its prior, matched enough, and (where it overlaps the Avia map) on the Avia surfaces. The
        residual only rejects: in a corridor a keyframe slid along the axis sits on the walls as well as a right
        one, so a low residual cannot vouch for a large correction (letting it do so: corridor map mean 878 mm)."""
        residual_ok = self.overlap < config.residual_min_points or self.residual_m <= config.max_residual_m
        return (
            self.inlier_fraction >= config.min_inlier_fraction
            and self.correction_m <= config.max_correction_m
            and self.correction_deg <= config.max_correction_deg
            and residual_ok
        )


def check_registration(guess: np.ndarray, pose: np.ndarray, inliers: int, source_size: int,
                       residuals: np.ndarray | None = None) -> FillCheck:  # fmt: skip
    """`residuals`: distances of the registered keyframe's points to trusted surfaces, inf where none is near."""
    delta = np.linalg.inv(guess) @ pose
    cos = np.clip((np.trace(delta[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    near = residuals[np.isfinite(residuals)] if residuals is not None else np.empty(0)
    return FillCheck(
        inliers / max(source_size, 1), float(np.linalg.norm(delta[:3, 3])), float(np.degrees(np.arccos(cos))),
        int(len(near)), float(np.median(near)) if len(near) else 0.0,
    )  # fmt: skip


def consensus(chunks: list[np.ndarray], voxel: float, min_views: int) -> np.ndarray:
    """Points of `chunks` (one per frame) in voxels that at least `min_views` chunks reach."""
    from lidarbench.pipeline.mapping.voxel_hash import views_per_point

    if not chunks:
        return np.empty((0, 3))
    if min_views <= 1:
        return np.concatenate(chunks)
    # one compiled hash pass (pandas' unique per chunk and value_counts: 4.4 of the fill's 30 s, hall/304)
    points, views = views_per_point(chunks, voxel)
    return points[views >= min_views]


def _deskewed(frame: CloudFrame, odometry: Odometry, k: int, extrinsic: np.ndarray) -> np.ndarray:
    """The frame's returns deskewed, in the sensor frame."""
    xyz, times = frame_xyz(frame.points)
    if k > 0:
        period = max(float(odometry.stamps[k] - odometry.stamps[k - 1]), 1e-3)
        motion = np.linalg.inv(odometry.poses[k - 1]) @ odometry.poses[k]
        xyz = deskew(xyz, times, np.linalg.inv(extrinsic) @ motion @ extrinsic, period)
    return xyz


def _preprocess(points: np.ndarray, resolution: float) -> Any:
    """small_gicp's downsampling (one thread: with more its output order varies run to run) and per-point
    covariances (2 threads: each point's from its own neighbours, identical with any number of threads)."""
    import small_gicp

    cloud = small_gicp.voxelgrid_sampling(points, resolution, num_threads=1)
    small_gicp.estimate_covariances(cloud, num_neighbors=10, num_threads=2)
    return cloud


def fill_from_spinning(
    frames: FrameSource,
    odometry: Odometry,
    extrinsic: np.ndarray,
    merged: MergedMap,
    submap_mids: np.ndarray,
    config: FillConfig,
    merge_config: MergeConfig,
    progress: Progress | None = None,
) -> tuple[np.ndarray, int, list[RangeImage]]:
    """(map points plus the added ones, number of OS0 frames used, the kept keyframes' range images for
    `carve_free_space` of the finished map)."""
    import small_gicp

    progress = progress or silent()
    threads = merge_config.num_threads
    tree = cKDTree(merged.points)
    # "is any map point closer than min_gap" of every return on a cell grid: exact, a third of the k-d tree's CPU
    near_map = PointGrid.of(merged.points, config.min_gap)
    target = _preprocess(merged.points, merge_config.fine_resolution)
    voxels = small_gicp.GaussianVoxelMap(config.voxel_resolution)
    voxels.set_lru(horizon=1 << 30, clear_cycle=1 << 30)  # keep every voxel: this is a map, not odometry
    voxels.insert(target)
    added: list[list[np.ndarray]] = []  # per accepted keyframe: its frames' new points
    views: list[RangeImage] = []  # per accepted keyframe: its range image, for free-space carving
    used = rejected = 0
    correction: np.ndarray | None = None
    key_correction: np.ndarray | None = None  # of the last keyframe, None when it was left out
    total = len(odometry.stamps)
    for i in range(len(frames)):
        if i % config.stride >= config.frames_per_key or (i % config.stride and key_correction is None):
            continue
        frame = frames[i]
        k = int(np.argmin(np.abs(odometry.stamps - frame.stamp)))
        xyz = _deskewed(frame, odometry, k, extrinsic)
        base = transform(xyz, extrinsic)
        if i % config.stride == 0:
            key_correction = None
            # the prior is the odometry increment since the last kept frame, so the check below measures
            # how far VGICP moved the frame from what the odometry says, not the odometry's accumulated drift
            if correction is None:
                correction = _correction_at(float(frame.stamp), merged, submap_mids)
            source = _preprocess(base, config.source_resolution)
            guess = correction @ odometry.poses[k]
            result = small_gicp.align(voxels, source, guess, max_correspondence_distance=merge_config.fine_max_distance,
                                      num_threads=threads, max_iterations=merge_config.max_iterations)  # fmt: skip
            pose = np.asarray(result.T_target_source)
            moved = transform(np.ascontiguousarray(source.points()[:, :3]), pose)
            # 2 threads: each query is answered alone, so the result does not depend on them
            residuals, _ = tree.query(moved, k=1, distance_upper_bound=config.residual_overlap_m, workers=2)
            check = check_registration(guess, pose, int(result.num_inliers), source.size(), residuals)
            if not check.accepted(config):
                progress.log(f"fill: keyframe {i} left out with its frames ({check})")
                rejected += 1
                continue
            correction = key_correction = pose @ np.linalg.inv(odometry.poses[k])
            voxels.insert(source, pose)
            views.append(RangeImage.of(xyz, pose @ extrinsic, config.carve))
            if added:  # the finished keyframe's frames, as 1 cm voxel means (memory: every frame is kept)
                added[-1] = [voxel_mean(np.concatenate(added[-1]), config.group_voxel)] if added[-1] else []
            added.append([])
        pose = key_correction @ odometry.poses[k]
        world = transform(base, pose)
        added[-1].append(world[~near_map.any_within(world, config.min_gap)])
        used += 1
        progress.update("fill", i / max(total, 1), f"OS0 frame {i + 1}/{total}, {rejected} keyframes left out")
    progress.update("fill", 1.0, f"{used} OS0 frames, {rejected} keyframes left out (registration off its prior)")
    extra = consensus([np.concatenate(a) for a in added if a], config.consensus_voxel, config.min_views)
    points = np.concatenate([merged.points, extra]) if len(extra) else merged.points
    return points, used, views
