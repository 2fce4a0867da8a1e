"""Point-cloud files (PCD, PLY): the one reader and writer, through open3d (imported only when a file is read or
written, so that importing this module stays cheap)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lidarbench.pipeline.errors import LidarbenchError

CLOUD_SUFFIXES = (".pcd", ".ply")


class PointCloudError(LidarbenchError, ValueError):
    """A point-cloud file that cannot be read or written; the message names the file."""


def read_points(path: str | Path) -> np.ndarray:
    """The xyz (N, 3) float64 of a PCD or PLY file; a clear error for missing, unsupported or empty files."""
    return read_points_and_colours(path)[0]


def read_points_and_colours(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float64 positions and (N, 3) uint8 colours (None when the file has none)."""
    import open3d as o3d

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(2, "no such point cloud file", str(p))
    if p.suffix.lower() not in CLOUD_SUFFIXES:
        raise PointCloudError(f"{p}: unsupported point cloud format {p.suffix!r} (expected .pcd or .ply)")
    cloud = o3d.io.read_point_cloud(str(p))
    xyz = np.asarray(cloud.points, dtype=np.float64)
    if len(xyz) == 0:
        raise PointCloudError(f"{p}: the file holds no points (unreadable or empty)")
    colours = (np.asarray(cloud.colors) * 255).astype(np.uint8) if cloud.has_colors() else None
    return xyz, colours


def write_points(path: str | Path, points: np.ndarray) -> Path:
    """Write the xyz of (N, >=3) points as binary PCD or PLY (by the suffix)."""
    import open3d as o3d

    p = Path(path)
    if p.suffix.lower() not in CLOUD_SUFFIXES:
        raise PointCloudError(f"{p}: unsupported point cloud format {p.suffix!r} (expected .pcd or .ply)")
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(xyz)))
    if not o3d.io.write_point_cloud(str(p), cloud, write_ascii=False, compressed=False):
        raise OSError(f"{p}: could not write the point cloud")
    return p


def scan_files(folder: str | Path) -> list[Path]:
    """PCD/PLY files of a folder in file-name order."""
    d = Path(folder)
    if not d.is_dir():
        raise NotADirectoryError(f"{d}: not a folder of scans")
    files = sorted(f for f in d.iterdir() if f.suffix.lower() in CLOUD_SUFFIXES)
    if not files:
        raise PointCloudError(f"{d}: no .pcd or .ply scans in the folder")
    return files
