"""The NDT map: one normal distribution (mean, regularised covariance) per occupied cell."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lidarbench.pipeline.errors import LocalizationError
from lidarbench.pipeline.ndt import _kernels
from lidarbench.pipeline.ndt.config import NdtConfig, NeighborSearch
from lidarbench.pipeline.ndt.neighbourhood import Neighbourhood, build_neighbourhood


@dataclass(frozen=True)
class NdtMap:
    """Cells of side `resolution` holding at least `min_points_per_voxel` map points.

    means (M, 3), icovs (M, 3, 3) inverse covariances after eigenvalue regularisation, normals
    (M, 3) eigenvectors of the smallest eigenvalue, counts (M,), cells (M, 3) integer cell
    coordinates, and the hash table (table_keys, table_values) the compiled kernels look cells up
    in."""

    resolution: float
    means: np.ndarray
    icovs: np.ndarray
    normals: np.ndarray
    counts: np.ndarray
    cells: np.ndarray
    table_keys: np.ndarray
    table_values: np.ndarray
    n_points: int
    # per neighbour-search method, built on first use, and the packed cells (an instance-level memo)
    _memo: dict = field(default_factory=dict, compare=False, repr=False)

    def __len__(self) -> int:
        return len(self.means)

    def neighbourhood(self, method: NeighborSearch) -> Neighbourhood:
        method = NeighborSearch(method)
        if method not in self._memo:
            self._memo[method] = build_neighbourhood(self.cells, self.means, self.resolution, method)
        return self._memo[method]

    def packed(self) -> np.ndarray:
        """(M, 12) per cell: mean, inverse covariance (upper triangle 00 01 02 11 12 22), normal: what the score
        kernel reads of a cell, in one row (one or two cache lines instead of three arrays' worth)."""
        if "packed" not in self._memo:
            upper = self.icovs[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]
            self._memo["packed"] = np.ascontiguousarray(np.concatenate([self.means, upper, self.normals], axis=1))
        return self._memo["packed"]

    @classmethod
    def build(cls, points: np.ndarray, config: NdtConfig | None = None) -> NdtMap:
        """Voxelise map points (N, 3) and fit a Gaussian per cell, as PCL's VoxelGridCovariance:
        sample covariance, eigenvalues below `eigenvalue_ratio` of the largest raised to it."""
        config = config or NdtConfig()
        pts = _finite_xyz(points)
        if len(pts) == 0:
            raise LocalizationError("cannot build an NDT map from an empty point cloud")
        pts = np.ascontiguousarray(pts)
        cells, inverse, counts = _cells_of(pts, config.resolution)
        keep = counts >= config.min_points_per_voxel
        means = _grouped_mean(pts, inverse, counts)
        covs = _grouped_covariance(pts, inverse, counts, means)
        cells, means, covs, counts = cells[keep], means[keep], covs[keep], counts[keep]
        icovs, normals, good = _regularised_inverse(covs, config.eigenvalue_ratio)
        cells, means, icovs, normals, counts = cells[good], means[good], icovs[good], normals[good], counts[good]
        if len(cells) == 0:
            raise LocalizationError(
                f"no NDT cell has {config.min_points_per_voxel} points at resolution {config.resolution} m; "
                "the map is too sparse for this resolution"
            )
        keys, values = _kernels.build_table(np.ascontiguousarray(cells))
        return cls(
            resolution=float(config.resolution),
            means=np.ascontiguousarray(means),
            icovs=np.ascontiguousarray(icovs),
            normals=np.ascontiguousarray(normals),
            counts=counts,
            cells=cells,
            table_keys=keys,
            table_values=values,
            n_points=len(pts),
        )

    @classmethod
    def from_file(cls, path: str | Path, config: NdtConfig | None = None) -> NdtMap:
        """Build from a PCD or PLY point cloud file (read with open3d)."""
        from lidarbench.pipeline.pointcloud import read_points

        return cls.build(read_points(path), config)


def _finite_xyz(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"expected points of shape (N, 3), got {pts.shape}")
    pts = pts[:, :3]
    finite = np.isfinite(pts).all(axis=1)
    return pts if finite.all() else pts[finite]


def _cells_of(pts: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique integer cells (M, 3) in increasing packed-key order, each point's cell row, and points per cell."""
    offset = 1 << 20
    lo, hi = np.floor(pts.min(axis=0) / resolution), np.floor(pts.max(axis=0) / resolution)
    if max(np.abs(lo).max(), np.abs(hi).max()) >= offset:
        raise LocalizationError(
            f"map extends beyond {offset * resolution:.0f} m from the origin at {resolution} m cells")
    unique, inverse, counts = _kernels.group_cells(pts, float(resolution))
    mask = (1 << 21) - 1
    cells = np.stack([unique >> 42, (unique >> 21) & mask, unique & mask], axis=1) - offset
    return cells, inverse, counts


def _grouped_mean(pts: np.ndarray, inverse: np.ndarray, counts: np.ndarray) -> np.ndarray:
    return _kernels.grouped_sums(pts, inverse, len(counts)) / counts[:, None]


def _grouped_covariance(
    pts: np.ndarray, inverse: np.ndarray, counts: np.ndarray, means: np.ndarray
) -> np.ndarray:
    # centred second moments: numerically safe far from the origin (UTM-sized coordinates)
    return _kernels.grouped_moments(pts, inverse, means) / np.maximum(counts - 1, 1)[:, None, None]


def _regularised_inverse(covs: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse covariances with eigenvalues floored at `ratio` times the largest; cells whose
    points all coincide (largest eigenvalue ~0) are dropped."""
    if len(covs) == 0:
        return covs, np.zeros((0, 3)), np.zeros(0, dtype=bool)
    eigval, eigvec = np.linalg.eigh(covs)
    largest = eigval[:, 2]
    good = largest > 1e-12
    floored = np.maximum(eigval, ratio * largest[:, None])
    floored[~good] = 1.0
    icovs = np.einsum("nij,nj,nkj->nik", eigvec, 1.0 / floored, eigvec)
    normals = eigvec[:, :, 0]
    return icovs, normals, good
