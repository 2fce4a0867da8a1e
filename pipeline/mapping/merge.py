"""Submaps merged into one map by GICP against the growing map, each starting from its rough pose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.errors import MappingError
from lidarbench.pipeline.mapping.config import MergeConfig
from lidarbench.pipeline.mapping.submaps import Submap
from lidarbench.pipeline.progress import Progress, silent
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class Placement:
    """Where a submap went: refined pose, and how well it matched the map before it."""

    pose: np.ndarray  # 4x4 base_link -> map
    correction: np.ndarray  # refined @ inv(rough): what GICP changed
    fitness: float  # fraction of (downsampled) submap points within fitness_distance of the map
    inlier_rmse: float  # m, over those points
    iterations: int
    converged: bool
    merged: bool = True  # False: too little overlap (fitness < min_fitness) or moved beyond reach: left out
    moved_m: float = 0.0  # how far GICP moved the submap's centroid from where `init` put it
    reach_m: float = float("inf")  # the farthest it was allowed to (MergeConfig.max_correction_m)


@dataclass
class MergedMap:
    points: np.ndarray  # (N, 3) float64 in the map frame
    placements: list[Placement]


def reach(submap: Submap, anchors: list[Submap], config: MergeConfig) -> float:
    """How far (m) GICP may move `submap` from its initial pose: odometry drift grows with the path travelled
    since the nearest submap already in the map (`anchors`)."""
    if not anchors:
        return config.max_correction_m
    travelled = min(abs(submap.travelled_m - a.travelled_m) for a in anchors)
    return config.max_correction_m + config.max_correction_per_m * travelled


def place(target: np.ndarray, submap: Submap, init: np.ndarray, config: MergeConfig,
          reach_m: float = float("inf")) -> Placement:  # fmt: skip
    """GICP of one submap against `target` from `init`, scored against the same target; left out when it
    matches too little or GICP moved it farther than `reach_m`."""
    source = _sample(submap.points, config.fine_resolution)
    if np.isfinite(reach_m):  # what it may match, moved at most reach_m, for GICP and the fitness tree alike
        target = _near_target(target, _transform(source, init), np.eye(4), reach_m + 2 * config.coarse_max_distance)
    pose, iterations, converged = gicp(target, source, init, config, reach_m)
    moved = _moved(source, init, pose)
    score, rmse = fitness(cKDTree(target), _transform(source, pose), config.fitness_distance)
    correction = pose @ np.linalg.inv(submap.rough_pose)
    merged = score >= config.min_fitness and moved <= reach_m
    return Placement(pose, correction, score, rmse, iterations, converged, merged, moved, reach_m)


def _moved(source: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance (m) between the centroid of `source` placed at pose `a` and at pose `b`."""
    if not len(source):
        return 0.0
    centroid = np.append(source.mean(axis=0), 1.0)
    return float(np.linalg.norm((b @ centroid - a @ centroid)[:3]))


def gicp(target: np.ndarray, source: np.ndarray, init: np.ndarray, config: MergeConfig,
         reach_m: float = float("inf")) -> tuple[np.ndarray, int, bool]:  # fmt: skip
    """T_target_source, coarse then fine; returns (T, iterations, converged of the fine stage). A coarse stage
    that moved the source beyond `reach_m` returns at once: it slid along a repetitive structure (a hall's
    columns: 3 m in 49 iterations, still going), and the fine stage would only slide on."""
    import small_gicp

    transform = init
    iterations, converged = 0, False
    stages = [
        (config.coarse_resolution, config.coarse_max_distance),
        (config.fine_resolution, config.fine_max_distance),
    ]
    for resolution, max_distance in stages:
        margin = max_distance + config.coarse_max_distance
        near = _near_target(source, target, transform, margin)
        if len(near) < 10:  # nothing to register: the submap stays where it is, unconverged
            return transform, iterations, False
        # and the target near the source, with room for the stage's move and each point's covariance neighbours:
        # small_gicp builds the k-d tree and covariances of all it is given, on one thread (the retry against the
        # whole map plus the OS0 fill took ~5 s on a hall)
        local = _near_target(target, _transform(near, transform), np.eye(4), margin + config.coarse_max_distance)
        result = small_gicp.align(
            local,
            near,
            init_T_target_source=transform,
            registration_type=config.registration_type,
            downsampling_resolution=resolution,
            voxel_resolution=max(resolution * 2, max_distance),
            max_correspondence_distance=max_distance,
            num_threads=config.num_threads,
            max_iterations=config.max_iterations,
        )
        transform = np.asarray(result.T_target_source)
        iterations += int(result.iterations)
        converged = bool(result.converged)
        if _moved(source, init, transform) > reach_m:
            return transform, iterations, False
    return transform, iterations, converged


def _near_target(source: np.ndarray, target: np.ndarray, pose: np.ndarray, margin: float) -> np.ndarray:
    """The source points at `pose` in or next to a cell (edge `margin`) holding target points: all those within
    `margin` of the target. The others cannot find a correspondence unless GICP moves the submap by more than the
    margin less the correspondence distance, and small_gicp's k-d tree is slow for queries far from every point:
    a corridor submap that barely overlaps the map took 6.2 s of CPU in the fine stage whole, 0.1 s cropped (1 m
    beyond the correspondence distance; pose 0.3 mm apart)."""
    from lidarbench.pipeline.mapping.kernels import PointGrid
    from lidarbench.pipeline.mapping.kernels import transform as carry

    if len(source) == 0 or len(target) == 0:
        return source[:0]
    return source[PointGrid.of(target, margin).touches(carry(np.ascontiguousarray(source), pose))]


def fitness(target_tree: cKDTree, source: np.ndarray, distance: float) -> tuple[float, float]:
    """(fraction of source points with a target point within `distance`, RMSE over those)."""
    if len(source) == 0:
        return 0.0, float("nan")
    d, _ = target_tree.query(source, k=1, distance_upper_bound=distance, workers=-1)
    inliers = np.isfinite(d)
    rmse = float(np.sqrt(np.mean(d[inliers] ** 2))) if inliers.any() else float("nan")
    return float(inliers.mean()), rmse


def _transform(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    from lidarbench.pipeline.mapping.kernels import transform

    return transform(np.ascontiguousarray(points, dtype=np.float64), pose)


def _sample(points: np.ndarray, resolution: float) -> np.ndarray:
    from lidarbench.pipeline.mapping.denoise import voxel_mean

    return voxel_mean(points, resolution)


def merge_submaps(submaps: list[Submap], config: MergeConfig, progress: Progress | None = None) -> MergedMap:
    """The first submap stays at its rough pose and fixes the map frame; each next one is registered to
    the union of those before it. A submap that overlaps too little (fitness < min_fitness) is left out:
    at its rough pose it would put a dense, wrongly placed surface into the map (see retry_submaps)."""
    progress = progress or silent()
    if not submaps:
        raise MappingError("no submaps to merge (no still period with solid-state lidar frames)")
    placed: list[np.ndarray] = []
    sparse: list[np.ndarray] = []
    placements: list[Placement] = []
    for i, submap in enumerate(submaps):
        progress.update("merge", i / len(submaps), f"submap {i + 1}/{len(submaps)}")
        if i == 0:
            placement = Placement(submap.rough_pose, np.eye(4), 1.0, 0.0, 0, True)
        else:
            anchors = [s for s, p in zip(submaps, placements, strict=False) if p.merged]
            placement = place(np.concatenate(sparse), submap, submap.rough_pose, config, reach(submap, anchors, config))
        placements.append(placement)
        if placement.merged:
            world = _transform(submap.points, placement.pose)
            placed.append(world)
            sparse.append(_sample(world, config.fine_resolution * 0.5))
    progress.update("merge", 1.0, f"{sum(p.merged for p in placements)}/{len(submaps)} submaps merged")
    return MergedMap(np.concatenate(placed), placements)


def retry_submaps(submaps: list[Submap], merged: MergedMap, extra: np.ndarray, config: MergeConfig) -> MergedMap:
    """Submaps left out for too little overlap, registered again against the map plus `extra` points
    (the OS0 fill), from their rough pose corrected like the nearest merged submap; merged if they now
    match."""
    if all(p.merged for p in merged.placements):
        return merged
    target = _sample(np.concatenate([merged.points, extra]), config.fine_resolution * 0.5)
    mids = np.array([0.5 * (s.period.start + s.period.stop) for s in submaps])
    good = [i for i, p in enumerate(merged.placements) if p.merged]
    placements = list(merged.placements)
    parts = [merged.points]
    for i, p in enumerate(merged.placements):
        if p.merged:
            continue
        nearest = min(good, key=lambda j: abs(mids[j] - mids[i]))
        init = merged.placements[nearest].correction @ submaps[i].rough_pose
        anchors = [submaps[j] for j in good]
        placements[i] = place(target, submaps[i], init, config, reach(submaps[i], anchors, config))
        if placements[i].merged:
            parts.append(_transform(submaps[i].points, placements[i].pose))
    return MergedMap(np.concatenate(parts), placements)
