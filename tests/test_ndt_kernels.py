"""The compiled NDT pieces against their plain numpy definitions: the map's cell grouping (np.unique), the scan
voxel filter (misses, non-finite points, centroids moved by a velocity), the gyro rotation of a sweep (rotvecs and
Rodrigues), and the score's independence of the thread count."""

from __future__ import annotations

import numba
import numpy as np
from lidarbench.pipeline.ndt import NdtConfig, NdtMap, NeighborSearch, _kernels, preprocess_scan
from lidarbench.pipeline.ndt.gyro import GyroRotations
from lidarbench.pipeline.ndt.registration import ScanVoxels, _Problem
from scipy.spatial.transform import Rotation


def _cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    floor = np.c_[rng.uniform(-6, 6, (n, 2)), rng.normal(0, 0.005, n)]
    wall = np.c_[rng.uniform(-6, 6, n), np.full(n, 6.0) + rng.normal(0, 0.005, n), rng.uniform(0, 3, n)]
    return np.concatenate([floor, wall])


def test_cell_grouping_is_np_unique_of_the_packed_keys():
    pts = _cloud(np.random.default_rng(0), 20000) - 3.3
    unique, inverse, counts = _kernels.group_cells(pts, 0.75)
    c = np.floor(pts / 0.75).astype(np.int64) + (1 << 20)
    ref_unique, ref_inverse, ref_counts = np.unique((c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2], return_inverse=True,
                                                    return_counts=True)  # fmt: skip
    assert np.array_equal(unique, ref_unique)
    assert np.array_equal(inverse, ref_inverse.ravel())
    assert np.array_equal(counts, ref_counts)


def test_voxel_filter_drops_misses_and_non_finite_points_and_keeps_first_appearance_order():
    pts = np.array([[1.01, 2.02, 0.1], [np.nan, 1, 1], [0, 0, 0], [np.inf, 0, 0], [-np.inf, np.inf, 0],
                    [5.0, 5.0, 5.0], [1.05, 2.05, 0.12]])  # fmt: skip
    out = preprocess_scan(pts, NdtConfig(scan_voxel=0.3))
    assert np.allclose(out, [[1.03, 2.035, 0.11], [5.0, 5.0, 5.0]])
    far = preprocess_scan(pts, NdtConfig(scan_voxel=0.3, max_range=4.0))
    assert np.allclose(far, [[1.03, 2.035, 0.11]])


def test_moved_voxel_centroids_are_the_centroids_of_the_moved_points():
    rng = np.random.default_rng(1)
    pts = _cloud(rng, 3000)
    times = rng.uniform(0.0, 0.1, len(pts))
    config = NdtConfig(scan_voxel=0.3)
    voxels = ScanVoxels.of(pts, times, config)
    assert np.array_equal(voxels.centroids(np.zeros(3)), preprocess_scan(pts, config))
    velocity = np.array([0.8, -0.3, 0.05])
    sums = voxels.sums
    # the cells are those of the unmoved points; each centroid moves by velocity times its points' mean time
    expected = preprocess_scan(pts, config) + velocity[None, :] * (sums[:, 3:4] / sums[:, 4:5])
    assert np.allclose(voxels.centroids(velocity), expected, atol=1e-12)


def test_gyro_rotation_of_a_sweep_is_rodrigues_of_rotvecs():
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 2.0, 0.005)
    rate = np.c_[0.3 * np.sin(7 * t), 0.2 * np.cos(5 * t), np.full(len(t), 0.6)]
    gyro = GyroRotations.from_imu(t, rate, np.eye(3))
    columns = np.repeat(np.linspace(0.0, 0.1, 64, endpoint=False)[None, :], 16, axis=0).ravel()  # one time a column
    pts = rng.normal(0, 5, (len(columns), 3)).astype(np.float32)
    pts[7] = 0.0  # a miss stays one
    rotated = gyro.rotate(pts, 1.0, columns)
    expected = Rotation.from_rotvec(gyro.rotvecs(1.0, columns)).apply(pts.astype(np.float64))
    expected[7] = 0.0
    assert np.allclose(rotated, expected, atol=1e-9)


def test_score_terms_do_not_depend_on_the_thread_count():
    rng = np.random.default_rng(3)
    cloud = _cloud(rng, 30000)
    config = NdtConfig(neighbor_search=NeighborSearch.RADIUS, resolution=0.75)
    ndt_map = NdtMap.build(cloud, config)
    points = np.ascontiguousarray(cloud[::4] + rng.normal(0, 0.01, cloud[::4].shape))
    assert len(points) >= _kernels.PARALLEL_MIN_POINTS
    guess = np.eye(4)
    guess[:3, 3] = [0.03, -0.02, 0.01]
    problem = _Problem(ndt_map, points, guess, config)
    p = np.array([0.01, 0.0, -0.01, 0.002, -0.001, 0.003])
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = problem.evaluate(p)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        many = problem.evaluate(p)
    finally:
        numba.set_num_threads(threads)
    assert one.score == many.score and one.inliers == many.inliers and one.plane_sq == many.plane_sq
    assert np.array_equal(one.gradient, many.gradient) and np.array_equal(one.hessian, many.hessian)
