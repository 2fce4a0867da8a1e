"""Map clean-up: statistical outliers, surface projection (noise averaging), voxel mean."""

from __future__ import annotations

import numpy as np
from lidarbench.pipeline.mapping.config import DenoiseConfig
from lidarbench.pipeline.progress import Progress, silent


def _group(keys: np.ndarray, with_keys: bool = False) -> tuple[np.ndarray, ...]:
    """Per key its group index (groups in sorted key order, as np.unique), the group sizes and, when asked,
    the sorted keys: pandas' hash factorisation sorts only the distinct keys, 1.6x faster than np.unique."""
    import pandas as pd

    inverse, uniques = pd.factorize(keys, sort=True)
    counts = np.bincount(inverse, minlength=len(uniques))
    return (inverse, counts, np.asarray(uniques)) if with_keys else (inverse, counts)


def voxel_mean(points: np.ndarray, voxel: float) -> np.ndarray:
    """The mean of the points in each occupied voxel of edge `voxel` (float64 (M, 3))."""
    if voxel <= 0 or len(points) == 0:
        return np.asarray(points, dtype=np.float64)
    cells = np.floor(points / voxel).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]  # one int64 per cell
    inverse, counts = _group(keys)
    sums = np.stack([np.bincount(inverse, weights=points[:, k], minlength=len(counts)) for k in range(3)], axis=1)
    return sums / counts[:, None]


def remove_statistical_outliers(points: np.ndarray, nb_neighbors: int, std_ratio: float) -> np.ndarray:
    """Points whose mean distance to their neighbours is within `std_ratio` std of the global mean."""
    import small_gicp

    if len(points) <= nb_neighbors or nb_neighbors <= 0:
        return points
    # small_gicp's k-d tree: 3.7 s of CPU on a 2.9M-point map against scipy's 5.7 s, and each query is answered
    # alone, so 2 threads give the same neighbours as one
    points = np.ascontiguousarray(points, dtype=np.float64)
    tree = small_gicp.KdTree(points, num_threads=2)
    _, squared = tree.batch_knn_search(points, nb_neighbors + 1, num_threads=2)
    mean = np.sqrt(np.asarray(squared)[:, 1:]).mean(axis=1)
    return points[mean <= mean.mean() + std_ratio * mean.std()]



class _Grid:
    """Integer cells packed into one sortable int64 key each (with a one-cell margin for neighbours)."""

    def __init__(self, cells: np.ndarray) -> None:
        self.base = cells.min(axis=0) - 1
        self.span = cells.max(axis=0) - self.base + 2

    def key(self, cells: np.ndarray) -> np.ndarray:
        c = cells - self.base
        return (c[:, 0] * self.span[1] + c[:, 1]) * self.span[2] + c[:, 2]

    def cells(self, keys: np.ndarray) -> np.ndarray:
        z = keys % self.span[2]
        y = (keys // self.span[2]) % self.span[1]
        x = keys // (self.span[1] * self.span[2])
        return np.stack([x, y, z], axis=1) + self.base


def _cell_moments(points: np.ndarray, cell: float) -> tuple[_Grid, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The grid, sorted cell keys (M,), per point its cell index, and per cell: [count, sum of offsets
    from the cell centre] (M, 4) and the sum of their outer products (M, 3, 3)."""
    from lidarbench.pipeline.mapping.kernels import cell_moments

    cells = np.floor(points / cell).astype(np.int64)
    grid = _Grid(cells)
    inverse, _, keys = _group(grid.key(cells), with_keys=True)
    centres = (grid.cells(keys) + 0.5) * cell
    first, s2 = cell_moments(np.ascontiguousarray(points, dtype=np.float64), inverse, centres)
    return grid, keys, inverse, first, s2


def _block_planes(points: np.ndarray, cell: float, min_points: int = 0) -> tuple[np.ndarray, ...]:
    """Per occupied cell (centre, normal, curvature, count) of the plane fitted to the points of the 3x3x3
    block of cells around its own (blocks of fewer than `min_points` points: no fit, curvature inf). The block
    reaches at least one cell beyond the point on every side, so the range noise is not cut off along the normal
    (a single grid cell would cut it at its faces and pull the fit towards the cell's middle); and per point its
    cell."""
    from lidarbench.pipeline.mapping.kernels import block_sums

    grid, keys, inverse, first, s2 = _cell_moments(points, cell)
    occupied = grid.cells(keys)
    n, s1, ss = block_sums(keys, occupied - grid.base, first, s2, cell, grid.span)
    mean = s1 / n[:, None]
    fit = np.flatnonzero(n >= max(min_points, 1))  # numpy's eigh solves each matrix alone: a subset changes none
    cov = ss[fit] / n[fit, None, None] - mean[fit, :, None] * mean[fit, None, :]
    values, vectors = np.linalg.eigh(cov)
    curvature = np.full(len(n), np.inf)
    curvature[fit] = values[:, 0] / np.maximum(values.sum(axis=1), 1e-12)
    normal = np.zeros((len(n), 3))
    normal[fit] = vectors[:, :, 0]
    centre = mean + (occupied + 0.5) * cell
    return centre, normal, curvature, n, inverse


def project_to_surfaces(points: np.ndarray, cell: float, max_curvature: float, min_points: int = 10) -> np.ndarray:
    """Each point moved onto the plane fitted to the points around it (a 3x3x3 block of `cell`), where
    that neighbourhood is flat enough and dense enough; elsewhere (edges, corners, thin structures) it
    stays. Many noisy returns per plane make the projected point far more precise than any one return;
    `cell` should be at least ~2.5x the range noise so the block holds the noise's full depth."""
    if len(points) == 0 or cell <= 0:
        return points
    from lidarbench.pipeline.mapping.kernels import project

    centre, normal, curvature, count, inverse = _block_planes(points, cell, min_points)
    use = (curvature <= max_curvature) & (count >= min_points)
    return project(np.ascontiguousarray(points, dtype=np.float64), inverse, centre, np.ascontiguousarray(normal), use)


def denoise(points: np.ndarray, config: DenoiseConfig, progress: Progress | None = None) -> np.ndarray:
    """Surface projection of every return, voxel mean, then statistical outliers removed from the
    (much smaller) voxelised map."""
    progress = progress or silent()
    progress.update("denoise", 0.0, f"{len(points)} points")
    if config.surface_cell > 0:
        points = project_to_surfaces(
            points, config.surface_cell, config.surface_max_curvature, config.surface_min_points
        )
    progress.update("denoise", 0.5, "surfaces fitted")
    fine = voxel_mean(points, config.voxel)
    progress.update("denoise", 0.7, f"{len(fine)} voxels")
    fine = remove_statistical_outliers(fine, config.nb_neighbors, config.std_ratio)
    progress.update("denoise", 1.0, f"{len(fine)} points")
    return fine
