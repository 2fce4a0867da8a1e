"""Files of a built map: map.pcd / map.ply, submaps.tum (refined), submaps_rough.tum, odometry.tum,
submaps.csv (per-submap fitness) and map.json (summary, settings, timings)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
from lidarbench.pipeline.geometry import matrices_to_pose
from lidarbench.pipeline.mapping.config import MapConfig
from lidarbench.pipeline.mapping.result import MapResult, summary
from lidarbench.pipeline.pointcloud import write_points
from lidarbench.pipeline.trajectory import Trajectory, write_tum


def poses_trajectory(stamps: np.ndarray, poses: np.ndarray, source: str) -> Trajectory:
    positions, quats = matrices_to_pose(np.asarray(poses))
    return Trajectory(np.asarray(stamps, dtype=np.float64), positions, quats, meta={"source": source})


def _submap_rows(result: MapResult) -> list[dict[str, object]]:
    rows = []
    for s in result.submaps:
        correction = s.pose @ np.linalg.inv(s.rough_pose)
        angle = float(np.degrees(np.arccos(np.clip((np.trace(correction[:3, :3]) - 1) / 2, -1, 1))))
        rows.append(
            {
                "index": s.index,
                "start": f"{s.start:.6f}",
                "stop": f"{s.stop:.6f}",
                "frames": s.frames,
                "raw_points": s.raw_points,
                "points": s.points,
                "fitness": f"{s.fitness:.6f}",
                "inlier_rmse": f"{s.inlier_rmse:.6f}",
                "iterations": s.iterations,
                "converged": int(s.converged),
                "poor": int(s.poor),
                "correction_m": f"{np.linalg.norm(correction[:3, 3]):.6f}",
                "correction_deg": f"{angle:.6f}",
            }
        )
    return rows


def write_map_outputs(result: MapResult, out_dir: Path, config: MapConfig, bag_path: Path) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {
        "pcd": out_dir / "map.pcd",
        "ply": out_dir / "map.ply",
        "submaps_tum": out_dir / "submaps.tum",
        "submaps_rough_tum": out_dir / "submaps_rough.tum",
        "odometry_tum": out_dir / "odometry.tum",
        "submaps_csv": out_dir / "submaps.csv",
        "json": out_dir / "map.json",
    }
    write_points(files["pcd"], result.points)
    write_points(files["ply"], result.points)
    stamps = np.array([s.stamp for s in result.submaps])
    write_tum(files["submaps_tum"], poses_trajectory(stamps, np.array([s.pose for s in result.submaps]), "gicp"))
    rough = np.array([s.rough_pose for s in result.submaps])
    write_tum(files["submaps_rough_tum"], poses_trajectory(stamps, rough, "odometry"))
    write_tum(files["odometry_tum"], poses_trajectory(result.odometry.stamps, result.odometry.poses, "kiss-icp"))
    rows = _submap_rows(result)
    with open(files["submaps_csv"], "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["index"])
        writer.writeheader()
        writer.writerows(rows)
    result.files = files
    doc = {
        "bag": str(bag_path),
        "frame": "base_link at the first spinning-lidar frame (odometry frame)",
        **summary(result),
        "extrinsics": {k: v.tolist() for k, v in result.extrinsics.items()},
        "config": config.to_dict(),
    }
    files["json"].write_text(json.dumps(doc, indent=2) + "\n")
    return files


def write_dense_map(out_dir: Path, points: np.ndarray) -> Path:
    """The ground truth's dense final map (map frame, the prior map's): map_dense.pcd (binary; no PLY copy, a
    dense map of a 15 s run holds ~6 M points)."""
    path = Path(out_dir) / "map_dense.pcd"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_points(path, points)
    return path
