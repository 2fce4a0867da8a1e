"""Optional last step of the ground truth (off by default): each NDT pose refined by GICP of the
(deskewed) scan against the dense prior map. NDT's cell Gaussians leave a small orientation bias that
depends on the cell and scan-voxel sizes, which GICP removes on still scans; but on the 25-30 s twin runs
measured so far it made the in-motion rotation error larger (lab 0.109 -> 0.173 deg, corridor 0.171 ->
0.246 deg), so it stays an option. A refinement that moves a pose by more than the limits, or does not
converge, is rejected and the NDT pose kept."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.geometry import invert
from lidarbench.pipeline.mapping.odometry import deskew
from lidarbench.pipeline.progress import Progress, silent
from scipy.spatial.transform import Rotation


@dataclass
class RefineConfig:
    enabled: bool = False
    map_resolution: float = 0.05
    scan_resolution: float = 0.1
    max_distance: float = 0.3
    max_iterations: int = 30
    min_range: float = 0.3
    max_translation: float = 0.2  # m a refinement may move a pose
    max_rotation_deg: float = 2.0
    num_threads: int = 2


def refine_poses(
    map_points: np.ndarray,
    scans: Iterable[tuple],
    stamps: np.ndarray,
    poses: np.ndarray,
    poor: np.ndarray,
    config: RefineConfig,
    progress: Progress | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(refined sensor poses (N, 4, 4), per scan whether the refinement was accepted). `scans` yields
    (stamp, xyz[, times]) in the order of `poses`; deskew uses the motion between consecutive poses."""
    import small_gicp

    progress = progress or silent()
    target, tree = small_gicp.preprocess_points(map_points, config.map_resolution, num_threads=config.num_threads)
    out = poses.copy()
    accepted = np.zeros(len(poses), dtype=bool)
    for k, item in enumerate(scans):
        if k >= len(poses):
            break
        if k % 10 == 0:
            progress.update("refine", k / len(poses), f"scan {k}/{len(poses)}")
        if poor[k]:
            continue
        xyz = np.asarray(item[1], dtype=np.float64)[:, :3]
        keep = np.linalg.norm(xyz, axis=1) >= config.min_range
        xyz = xyz[keep]
        if len(item) > 2 and k > 0:
            times = np.asarray(item[2], dtype=np.float64)[keep]
            xyz = deskew(xyz, times, invert(poses[k - 1]) @ poses[k], max(stamps[k] - stamps[k - 1], 1e-3))
        source, _ = small_gicp.preprocess_points(xyz, config.scan_resolution, num_threads=config.num_threads)
        result = small_gicp.align(target, source, tree, init_T_target_source=poses[k], registration_type="GICP",
                                  max_correspondence_distance=config.max_distance, num_threads=config.num_threads,
                                  max_iterations=config.max_iterations)  # fmt: skip
        pose = np.asarray(result.T_target_source)
        step = invert(poses[k]) @ pose
        angle = np.degrees(np.linalg.norm(Rotation.from_matrix(step[:3, :3]).as_rotvec()))
        if (
            result.converged
            and np.linalg.norm(step[:3, 3]) <= config.max_translation
            and angle <= config.max_rotation_deg
        ):
            out[k] = pose
            accepted[k] = True
    progress.update("refine", 1.0, f"{int(accepted.sum())}/{len(poses)} refined")
    return out, accepted
