"""Compile and cache the prior-map and dense-map kernels ahead of time (`python -m lidarbench.pipeline.mapping.warm`,
run by `make` beside the NDT one), so a fresh install's first `lidarbench build-map` / `groundtruth` does not spend
its first ~10 s of CPU in numba (the machine code is kept in the package's __pycache__)."""

from __future__ import annotations

import time

import numpy as np
from lidarbench.pipeline.bags.layouts import NORMALISED_DTYPE
from lidarbench.pipeline.mapping.carve import RangeImage, carve_free_space
from lidarbench.pipeline.mapping.config import CarveConfig, DenoiseConfig, SeeThroughConfig
from lidarbench.pipeline.mapping.denoise import denoise
from lidarbench.pipeline.mapping.densify import DenseConfig, keep_cells
from lidarbench.pipeline.mapping.fill import consensus
from lidarbench.pipeline.mapping.kernels import PointGrid, transform
from lidarbench.pipeline.mapping.odometry import frame_xyz
from lidarbench.pipeline.mapping.seethrough import seen_through
from lidarbench.pipeline.mapping.voxel_hash import VoxelHash


def _frame(rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """A decoded cloud (the bag reader's normalised layout) of a floor and two walls around the sensor."""
    floor = np.c_[rng.uniform(-5, 5, (n, 2)), np.full(n, -1.0)]
    wall = np.c_[rng.uniform(-5, 5, n), np.full(n, 5.0), rng.uniform(-1, 2, n)]
    side = np.c_[np.full(n, 5.0), rng.uniform(-5, 5, n), rng.uniform(-1, 2, n)]
    xyz = np.concatenate([floor, wall, side])
    cloud = np.zeros(len(xyz), NORMALISED_DTYPE)
    for axis, name in enumerate("xyz"):
        cloud[name] = xyz[:, axis]
    cloud["time"] = np.linspace(0.0, 0.1, len(xyz))
    return cloud


def warm() -> float:
    """Run every mapping kernel once with the argument types the pipeline passes; seconds taken."""
    start = time.perf_counter()
    cloud = _frame(np.random.default_rng(0))
    xyz, _ = frame_xyz(cloud)
    pose = np.eye(4)
    moved = transform(xyz, pose)
    grid = PointGrid.of(moved, 0.1)
    grid.any_within(moved, 0.05)
    grid.touches(moved)
    carve = CarveConfig()
    view = RangeImage.of(xyz, pose, carve)
    carve_free_space(moved, [view, view], carve)
    denoise(moved, DenoiseConfig())
    table = VoxelHash(0.02, capacity_bits=4)  # small: it grows, so its rehash kernel compiles too
    valid = np.ones(len(cloud), dtype=bool)
    table.add((cloud["x"], cloud["y"], cloud["z"]), valid, np.zeros(len(cloud), np.int64), np.eye(3)[None],
              np.zeros((1, 3)), observer=0)  # fmt: skip
    table.means()
    seen_through(moved, np.zeros_like(moved), SeeThroughConfig(plane_min_points=3))
    keep_cells(moved, moved[::500], moved[::10], DenseConfig(support_cell_m=0.25))
    consensus([moved, moved], 0.1, 2)
    return time.perf_counter() - start


if __name__ == "__main__":
    print(f"mapping kernels compiled and cached in {warm():.1f} s")
