"""The ground truth's dense final map (pipeline.mapping.densify): the compiled voxel accumulator against the
numpy voxel mean, the scan velocities, the sparse-cell filter, and the whole stage on the shared short twin (ideal
preset) from its exact poses: close to the true surface and covering what the lidars hit."""

import numpy as np
from lidarbench.pipeline.mapping.denoise import voxel_mean
from lidarbench.pipeline.mapping.densify import DenseConfig, ScanPoses, dense_map, drop_sparse
from lidarbench.pipeline.mapping.voxel_hash import VoxelHash
from scipy.spatial.transform import Rotation


def test_voxel_hash_gives_the_voxel_means_of_the_transformed_points():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-2, 2, (20_000, 3)).astype(np.float32)
    groups = rng.integers(0, 4, len(xyz))
    rot = Rotation.from_rotvec(rng.normal(0, 0.3, (4, 3))).as_matrix()
    trans = rng.normal(0, 1, (4, 3))
    valid = rng.random(len(xyz)) > 0.1
    table = VoxelHash(0.1, capacity_bits=4)  # from 16 slots: the table grows several times
    for part in np.array_split(np.arange(len(xyz)), 3):
        table.add(tuple(xyz[part, k] for k in range(3)), valid[part], groups[part], rot, trans)
    means, counts = table.means()

    moved = np.einsum("nij,nj->ni", rot[groups], xyz.astype(np.float64)) + trans[groups]
    expected = voxel_mean(moved[valid], 0.1)
    assert counts.sum() == valid.sum() and len(means) == len(expected)
    order = np.lexsort(means.T)
    assert np.allclose(means[order], expected[np.lexsort(expected.T)], atol=1e-9)


def test_scan_velocities_are_in_each_scans_own_frame():
    stamps = np.arange(5) * 0.1
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()  # sensor x is world y
    poses[:, 1, 3] = 0.8 * stamps  # moving 0.8 m/s along world y
    v = ScanPoses(stamps, poses, np.ones(5, dtype=bool)).velocities()
    assert np.allclose(v, [0.8, 0.0, 0.0])


def test_drop_sparse_keeps_dense_cells_only():
    rng = np.random.default_rng(1)
    wall = np.c_[rng.uniform(0, 1, 5000), rng.uniform(0, 1, 5000), np.zeros(5000)]
    strays = np.array([[5.0, 5.0, 5.0], [9.0, 1.0, 2.0]])
    kept = drop_sparse(np.concatenate([wall, strays]), 0.2, 6)
    assert len(kept) == len(wall) and np.all(kept[:, 2] == 0.0)


def test_dense_map_of_a_short_twin_from_its_exact_poses(short_twin):
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.geometry import pose_matrices
    from lidarbench.pipeline.mapping.groundtruth import DeskewConfig, gyro_for
    from lidarbench.pipeline.mapping.report import map_surface_error
    from lidarbench.pipeline.mapping.sources import bag_extrinsics
    from lidarbench.pipeline.mapping.twin_checks import map_completeness, observed_surface, sim_still_intervals
    from lidarbench.pipeline.progress import silent
    from lidarbench.pipeline.trajectory import read_trajectory

    truth = read_trajectory(short_twin.trajectory, "tum").trajectory
    with open_bag(short_twin.bag) as bag:
        manifest = bag.manifest
        spin, solid = manifest.sensor("OS0").name, manifest.sensor("Avia").name
        published = bag_extrinsics(short_twin.bag, manifest, None)
        extrinsics = {s: published.matrix(manifest, s) for s in (spin, solid)}
        stamps = bag.stamps(spin)
        gyro = gyro_for(bag, extrinsics, spin, sim_still_intervals(short_twin.bag) or [], DeskewConfig(), silent())
    rot = Rotation.from_quat(truth.quaternions)
    from scipy.spatial.transform import Slerp

    at = np.clip(stamps, truth.stamps[0], truth.stamps[-1])
    quats = Slerp(truth.stamps, rot)(at).as_quat()
    positions = np.stack([np.interp(at, truth.stamps, truth.positions[:, k]) for k in range(3)], axis=1)
    poses = ScanPoses(stamps, pose_matrices(positions, quats) @ extrinsics[spin], np.ones(len(stamps), dtype=bool))

    points = dense_map(short_twin.bag, poses, extrinsics, spin, gyro, DenseConfig()).points
    surface = map_surface_error(points, np.eye(4), short_twin.mesh)
    observed = observed_surface(short_twin.bag, short_twin.mesh, truth, [spin, solid])
    covered = map_completeness(points, observed, truth.positions)
    print(surface, {k: covered[k] for k in ("completeness", "completeness_near", "observed_samples")})
    assert surface["mean_m"] <= 0.01
    assert covered["completeness"] >= 0.9


def test_near_support_keeps_the_block_around_the_prior_map():
    from lidarbench.pipeline.mapping.densify import near_support

    rng = np.random.default_rng(2)
    floor = np.c_[rng.uniform(0, 1, 1000), rng.uniform(0, 1, 1000), np.zeros(1000)]
    points = np.array([[0.5, 0.5, 0.1], [0.5, 0.5, 0.2], [0.5, 0.5, 0.5], [3.0, 3.0, 0.0], [-0.1, 0.5, 0.0]])
    kept = near_support(points, floor, 0.15)
    assert kept.tolist() == points[[0, 1, 4]].tolist()


def _cell_keys(points: np.ndarray, cell: float) -> list[tuple[int, int, int]]:
    return [tuple(c) for c in np.floor(points / cell).astype(np.int64)]


def test_compiled_cell_tests_match_plain_python_counting():
    """The hash-table cell tests (dense map support and sparse cells, the fill's view consensus) against counting
    cells in Python, on points either side of zero and on cell faces."""
    from collections import Counter

    from lidarbench.pipeline.mapping.voxel_hash import cell_point_counts, near_cells, views_per_point

    rng = np.random.default_rng(3)
    points = np.round(rng.uniform(-1.0, 1.0, (3000, 3)), 1)  # many exactly on cell faces (0.2 m cells)
    points[::3] += rng.normal(0, 0.03, (1000, 3))
    keys = _cell_keys(points, 0.2)
    per_cell = Counter(keys)
    assert list(cell_point_counts(points, 0.2)) == [per_cell[k] for k in keys]

    support = rng.uniform(-0.6, 0.4, (40, 3))
    occupied = set(_cell_keys(support, 0.2))
    expected = [any((k[0] + i, k[1] + j, k[2] + m) in occupied for i in (-1, 0, 1) for j in (-1, 0, 1)
                    for m in (-1, 0, 1)) for k in keys]  # fmt: skip
    near = near_cells(points, support, 0.2)
    assert list(near) == expected and 0 < near.sum() < len(points)

    chunks = [points[:1000], points[1000:2000], points[500:1500], points[2000:]]
    stacked, views = views_per_point(chunks, 0.2)
    reach = Counter(k for c in chunks for k in set(_cell_keys(c, 0.2)))
    assert np.array_equal(stacked, np.concatenate(chunks))
    assert list(views) == [reach[k] for k in _cell_keys(stacked, 0.2)]
