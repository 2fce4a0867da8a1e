"""Settings of P2D-NDT registration and sequential localisation (Magnusson 2009, ch. 6)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from lidarbench.pipeline.errors import ConfigError


class NeighborSearch(str, Enum):
    """Which map cells a transformed scan point is scored against."""

    DIRECT1 = "direct1"  # the cell containing the point
    DIRECT7 = "direct7"  # that cell and its 6 face neighbours
    DIRECT26 = "direct26"  # the full 3x3x3 block
    RADIUS = "radius"  # every cell whose mean lies within one resolution (what PCL 1.13 does)


@dataclass(frozen=True)
class NdtConfig:
    """All knobs of map building, scan matching and sequential localisation.

    The defaults follow PCL's NormalDistributionsTransform where it has an equivalent (resolution
    1 m, outlier ratio 0.55, step size 0.1, 6 points per cell, eigenvalues floored at 1 % of the
    largest, cells whose mean lies within one resolution), except the convergence test: PCL
    compares its epsilon with the *squared* translation of the last step, so the customary 0.01
    stops after the first 10 cm step. Here both the translation and the rotation increment must
    fall below their own tolerance.
    """

    resolution: float = 1.0
    outlier_ratio: float = 0.55
    min_points_per_voxel: int = 6
    eigenvalue_ratio: float = 0.01
    # DIRECT7 by default, as Magnusson's and PCL's fast variant. RADIUS (PCL 1.13's own search) is more
    # accurate for ~15 % more time: 0.95 vs 1.35 mm RMSE over 16 twin indoor scans (bench/ndt_vs_pcl), so
    # the ground-truth pipeline (pipeline.mapping.groundtruth) chooses it explicitly.
    neighbor_search: NeighborSearch = NeighborSearch.DIRECT7

    # scan preprocessing; 0 disables the voxel filter
    scan_voxel: float = 0.3
    min_range: float = 0.0
    max_range: float = math.inf

    # Newton iterations with a More-Thuente line search
    step_size: float = 0.1
    max_iterations: int = 35
    translation_tolerance: float = 1e-4  # metres, on the last increment
    rotation_tolerance: float = 1e-4  # radians, on the last increment
    line_search_max_evals: int = 10
    compute_covariance: bool = False

    # sequential localisation
    deskew: bool = True  # undo motion within a sweep (scans with per-point times) by the motion model
    deskew_passes: int = 2  # >1: re-deskew with the velocity implied by the match itself, and re-match
    # >1: a scan is first matched with every coarse_stride-th of its filtered points only, and then polished with
    # all of them from there (the last deskew pass, or one more match): the first match, from the motion-model
    # prediction, takes most of the iterations, and on a subset each costs a fraction
    coarse_stride: int = 1
    min_fitness: float = 0.5  # fraction of scan points within reach of a map cell
    max_translation_jump: float = 0.5  # metres between the motion-model prediction and the match
    max_rotation_jump: float = math.radians(10.0)
    retry_poor: bool = True  # re-match a poor scan from other starting points before flagging it
    poor_pose: str = "prediction"  # what a flagged scan reports: "prediction" or "match"

    def __post_init__(self) -> None:
        if self.resolution <= 0:
            raise ConfigError(f"resolution must be positive, got {self.resolution}")
        if not 0.0 <= self.outlier_ratio < 1.0:
            raise ConfigError(f"outlier_ratio must be in [0, 1), got {self.outlier_ratio}")
        if self.min_points_per_voxel < 3:
            raise ConfigError("min_points_per_voxel must be at least 3 for a covariance")
        if self.max_iterations < 1:
            raise ConfigError("max_iterations must be at least 1")
        if self.coarse_stride < 1:
            raise ConfigError(f"coarse_stride must be at least 1, got {self.coarse_stride}")
        if self.poor_pose not in ("prediction", "match"):
            raise ConfigError(f"poor_pose must be 'prediction' or 'match', got {self.poor_pose!r}")
        object.__setattr__(self, "neighbor_search", NeighborSearch(self.neighbor_search))

    def gaussian_constants(self) -> tuple[float, float]:
        """d1, d2 of the Gaussian that approximates the mixed normal/uniform score (eq. 6.8)."""
        c1 = 10.0 * (1.0 - self.outlier_ratio)
        c2 = self.outlier_ratio / self.resolution**3
        d3 = -math.log(c2) if c2 > 0 else 0.0
        if c2 <= 0:  # no outliers: the score is the plain Gaussian
            return -1.0, 1.0
        d1 = -math.log(c1 + c2) - d3
        d2 = -2.0 * math.log((-math.log(c1 * math.exp(-0.5) + c2) - d3) / d1)
        return d1, d2
