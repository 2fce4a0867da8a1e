"""Free-space carving of the map: a map cell that a registered spinning-lidar keyframe saw *through* (its beam in
that direction returned from well beyond the cell) was empty at that moment, so it held something that moved (a
person walking past, a swaying branch). Each keyframe is kept as a range image (nearest return per
azimuth/elevation bin); a cell with at least `min_free` such votes, and more of them than keyframes that saw a
surface there, is removed with its points. The nearest return per bin makes the vote conservative: a bin that holds
a foreground edge and the background behind it never sees through the edge."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.mapping.config import CarveConfig


@dataclass(frozen=True)
class RangeImage:
    """Nearest return per (elevation, azimuth) bin of one scan, and where the sensor was (map frame)."""

    origin: np.ndarray  # (3,)
    rotation: np.ndarray  # (3, 3) sensor -> map
    ranges: np.ndarray  # (el_bins, az_bins) float32, inf where no return
    el_low: float  # rad, elevation of the lowest bin's lower edge
    el_step: float  # rad per elevation bin

    @classmethod
    def of(cls, xyz: np.ndarray, sensor_pose: np.ndarray, config: CarveConfig) -> RangeImage:
        """From a scan's returns in the sensor frame and the sensor's pose in the map."""
        from lidarbench.pipeline.mapping.kernels import range_image

        points = np.ascontiguousarray(xyz, dtype=np.float64).reshape(-1, 3)
        image, low, step = range_image(points, config.el_bins, config.az_bins)
        return cls(sensor_pose[:3, 3].copy(), sensor_pose[:3, :3].copy(), image, float(low), float(step))

    def add_votes(self, points: np.ndarray, config: CarveConfig, free: np.ndarray, hit: np.ndarray) -> None:
        """Adds per map point (C-contiguous float64 (N, 3)) whether this scan saw through it (`free`) and whether
        it saw a surface there (`hit`)."""
        from lidarbench.pipeline.mapping.kernels import carve_votes

        carve_votes(points, self.origin, self.rotation, self.ranges, self.nearest_around(config.reach_bins),
                    self.el_low, self.el_step, config.margin_m, config.margin_per_m, config.max_range_m, free,
                    hit)  # fmt: skip

    def nearest_around(self, reach: int) -> np.ndarray:
        """Per bin the nearest return within `reach` rows and columns of it (columns wrap around the scan)."""
        from scipy.ndimage import minimum_filter

        if reach <= 0:
            return self.ranges
        return minimum_filter(self.ranges, size=2 * reach + 1, mode=("nearest", "wrap"))


def carve_free_space(points: np.ndarray, views: list[RangeImage], config: CarveConfig) -> np.ndarray:
    """`points` without the cells (edge `config.cell_m`) that the keyframes `views` saw through."""
    import pandas as pd

    if not config.enabled or not views or len(points) == 0:
        return points
    cells = np.floor(points / config.cell_m).astype(np.int64)
    low = cells.min(axis=0)
    span = cells.max(axis=0) - low + 1
    keys = ((cells[:, 0] - low[0]) * span[1] + (cells[:, 1] - low[1])) * span[2] + (cells[:, 2] - low[2])
    inverse, uniques = pd.factorize(keys)
    counts = np.bincount(inverse, minlength=len(uniques))
    # cell means: where the cell's points actually are
    centres = np.stack([np.bincount(inverse, weights=points[:, k], minlength=len(uniques)) for k in range(3)], axis=1)
    centres /= counts[:, None]
    free = np.zeros(len(uniques), dtype=np.int32)
    hit = np.zeros(len(uniques), dtype=np.int32)
    for view in views:
        view.add_votes(centres, config, free, hit)
    gone = (free >= config.min_free) & (free > hit)
    return points[~gone[inverse]]
