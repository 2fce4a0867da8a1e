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
        r, az, el = _spherical(xyz)
        low, high = (float(el.min()), float(el.max())) if len(el) else (-0.1, 0.1)
        step = max(high - low, 1e-6) / config.el_bins
        rows, cols = _bins(az, el, low, step, config)
        image = np.full((config.el_bins, config.az_bins), np.inf, dtype=np.float32)
        np.minimum.at(image, (np.minimum(rows, config.el_bins - 1), cols), r.astype(np.float32))
        return cls(sensor_pose[:3, 3].copy(), sensor_pose[:3, :3].copy(), image, low, step)

    def votes(self, points: np.ndarray, config: CarveConfig) -> tuple[np.ndarray, np.ndarray]:
        """Per map point: (seen through by this scan, a surface seen there by this scan)."""
        r, az, el = _spherical((points - self.origin) @ self.rotation)
        rows, cols = _bins(az, el, self.el_low, self.el_step, config)
        inside = (el >= self.el_low) & (rows < config.el_bins) & (r <= config.max_range_m)
        measured = np.where(inside, self.ranges[np.minimum(rows, config.el_bins - 1), cols], np.inf)
        margin = config.margin_m + config.margin_per_m * r
        seen = np.isfinite(measured)
        return seen & (measured > r + margin), seen & (np.abs(measured - r) <= margin)


def _spherical(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    horizontal = np.hypot(xyz[:, 0], xyz[:, 1])
    return np.linalg.norm(xyz, axis=1), np.arctan2(xyz[:, 1], xyz[:, 0]), np.arctan2(xyz[:, 2], horizontal)


def _bins(az: np.ndarray, el: np.ndarray, low: float, step: float, config: CarveConfig) -> tuple[np.ndarray, ...]:
    cols = np.floor((az + np.pi) / (2 * np.pi) * config.az_bins).astype(np.int64) % config.az_bins
    rows = np.clip(np.floor((el - low) / step).astype(np.int64), 0, None)
    return np.minimum(rows, config.el_bins), cols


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
    centres = np.zeros((len(uniques), 3))
    np.add.at(centres, inverse, points)  # cell means: where the cell's points actually are
    centres /= np.bincount(inverse, minlength=len(uniques))[:, None]
    free = np.zeros(len(uniques), dtype=np.int32)
    hit = np.zeros(len(uniques), dtype=np.int32)
    for view in views:
        f, h = view.votes(centres, config)
        free += f
        hit += h
    gone = (free >= config.min_free) & (free > hit)
    return points[~gone[inverse]]
