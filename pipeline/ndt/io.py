"""Point cloud files (PCD, PLY) and folders of scans, read with open3d."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lidarbench.pipeline.errors import PointCloudError

CLOUD_SUFFIXES = (".pcd", ".ply")


def read_cloud(path: str | Path) -> np.ndarray:
    """The xyz (N, 3) float64 of a PCD or PLY file; a clear error for missing or empty files."""
    import open3d as o3d

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such point cloud file")
    if p.suffix.lower() not in CLOUD_SUFFIXES:
        raise PointCloudError(f"{p}: unsupported point cloud format {p.suffix!r} (expected .pcd or .ply)")
    cloud = o3d.io.read_point_cloud(str(p))
    pts = np.asarray(cloud.points, dtype=np.float64)
    if len(pts) == 0:
        raise PointCloudError(f"{p}: the file holds no points (unreadable or empty)")
    return pts


def write_cloud(path: str | Path, points: np.ndarray) -> None:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)[:, :3]))
    if not o3d.io.write_point_cloud(str(path), cloud):
        raise OSError(f"{path}: could not write the point cloud")


def scan_files(folder: str | Path) -> list[Path]:
    """PCD/PLY files of a folder in file-name order."""
    d = Path(folder)
    if not d.is_dir():
        raise NotADirectoryError(f"{d}: not a folder of scans")
    files = sorted(f for f in d.iterdir() if f.suffix.lower() in CLOUD_SUFFIXES)
    if not files:
        raise PointCloudError(f"{d}: no .pcd or .ply scans in the folder")
    return files
