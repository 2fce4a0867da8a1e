"""How well a calibrated sensor's cloud sits on the OS0's: point-to-plane distances and overlap."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import small_gicp
from lidarbench.pipeline.calibration.gicp import prepare


@dataclass(frozen=True)
class Residuals:
    median_point_to_plane_m: float
    overlap_fraction: float
    points: int


def residuals(
    targets: list[np.ndarray], sources: list[np.ndarray], extrinsic: np.ndarray,
    voxel: float = 0.02, gate: float = 0.1,
) -> Residuals:
    """Median |n . (E s - q)| over source points with a target neighbour within `gate`, and the
    fraction of source points that have one (the part of the sensor's view the OS0 also saw)."""
    distances, matched, total = [], 0, 0
    for target_points, source_points in zip(targets, sources, strict=True):
        target = prepare(target_points, voxel)
        source = prepare(source_points, voxel)
        p = source.points @ extrinsic[:3, :3].T + extrinsic[:3, 3]
        idx, sq = small_gicp.KdTree.batch_nearest_neighbor_search(target.tree, p, num_threads=2)
        idx, sq = np.asarray(idx), np.asarray(sq)
        ok = (idx >= 0) & (sq < gate * gate)
        normals = _normals(target.covs[idx[ok]])
        distances.append(np.abs(np.einsum("ni,ni->n", normals, p[ok] - target.points[idx[ok]])))
        matched += int(ok.sum())
        total += len(p)
    d = np.concatenate(distances) if distances else np.zeros(0)
    return Residuals(float(np.median(d)) if len(d) else float("nan"), matched / max(total, 1), total)


def _normals(covs: np.ndarray) -> np.ndarray:
    _, vectors = np.linalg.eigh(covs)
    return vectors[:, :, 0]
