"""Compile and cache the NDT kernels ahead of time (`python -m lidarbench.pipeline.ndt.warm`, run by `make`),
so that the first `lidarbench localize` of a fresh install registers its first scan without the ~10 s of
numba compilation (numba keeps the machine code in the package's __pycache__)."""

from __future__ import annotations

import time

import numpy as np
from lidarbench.pipeline.ndt.config import NdtConfig, NeighborSearch
from lidarbench.pipeline.ndt.gyro import GyroRotations
from lidarbench.pipeline.ndt.registration import register
from lidarbench.pipeline.ndt.sequence import localize_sequence
from lidarbench.pipeline.ndt.voxel_map import NdtMap


def _room(rng: np.random.Generator, n: int = 4000) -> np.ndarray:
    floor = np.c_[rng.uniform(-5, 5, (n, 2)), np.zeros(n)]
    wall_y = np.c_[rng.uniform(-5, 5, n), np.full(n, 5.0), rng.uniform(0, 3, n)]
    wall_x = np.c_[np.full(n, 5.0), rng.uniform(-5, 5, n), rng.uniform(0, 3, n)]
    return np.concatenate([floor, wall_y, wall_x])


def warm() -> float:
    """Run every kernel once (each neighbourhood, with and without the voxel filter); seconds taken."""
    start = time.perf_counter()
    points = _room(np.random.default_rng(0))
    guess = np.eye(4)
    guess[0, 3] = 0.05
    for search in NeighborSearch:
        for voxel in (0.0, 0.3):
            config = NdtConfig(neighbor_search=search, scan_voxel=voxel, compute_covariance=True)
            register(NdtMap.build(points, config), points[::7], guess, config)
    # a bag's float32 scans with per-point times, deskewed by a gyro and by the poses (the ground truth's path)
    config = NdtConfig(neighbor_search=NeighborSearch.RADIUS, coarse_stride=4)
    scan = points[::3].astype(np.float32)
    times = np.linspace(0.0, 0.1, len(scan))
    scans = [(0.1 * k, scan, times) for k in range(3)]
    gyro = GyroRotations.from_imu(np.linspace(-1.0, 2.0, 601), np.zeros((601, 3)), np.eye(3))
    ndt_map = NdtMap.build(points, config)
    localize_sequence(ndt_map, scans, guess, config, gyro=gyro)
    localize_sequence(ndt_map, scans, guess, config)
    return time.perf_counter() - start


if __name__ == "__main__":
    print(f"NDT kernels compiled and cached in {warm():.1f} s")
