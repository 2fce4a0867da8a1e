"""The ground truth's dense final map (pipeline.mapping.densify): the compiled voxel accumulator against the
numpy voxel mean, the scan velocities, the sparse-cell filter, and the whole stage on the shared short twin (ideal
preset) from its exact poses: close to the true surface and covering what the lidars hit."""

import numpy as np
from lidarbench.pipeline.mapping.denoise import voxel_mean
from lidarbench.pipeline.mapping.densify import DenseConfig, ScanPoses, dense_map, keep_cells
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


def _grid_wall(x: float, size: float, step: float = 0.02) -> np.ndarray:
    """A wall at `x` facing the origin, `size` m square, one voxel mean every `step` m."""
    u = (np.arange(round(size / step)) + 0.5) * step - size / 2  # off the cell faces
    y, z = np.meshgrid(u, u)
    return np.c_[np.full(y.size, x), y.ravel(), z.ravel()]


def test_keep_cells_drops_sparse_cells_near_the_path():
    rng = np.random.default_rng(1)
    wall = np.c_[rng.uniform(0, 1, 5000), rng.uniform(0, 1, 5000), np.zeros(5000)]
    strays = np.array([[5.0, 5.0, 5.0], [9.0, 1.0, 2.0]])
    keep = keep_cells(np.concatenate([wall, strays]), np.zeros((1, 3)), None, DenseConfig())
    assert keep[: len(wall)].all() and not keep[len(wall):].any()


def test_keep_cells_keeps_the_block_around_the_prior_map():
    rng = np.random.default_rng(2)
    floor = np.c_[rng.uniform(0, 1, 1000), rng.uniform(0, 1, 1000), np.zeros(1000)]
    # dense patches (a cell of 0.2 m holds 6+ of them) at several places; the path is below the floor, so every
    # line of sight to them crosses the floor's cells and only the support test decides
    patches = [(0.5, 0.5, 0.1), (0.5, 0.5, 0.2), (0.5, 0.5, 0.5), (3.0, 3.0, 0.0), (-0.1, 0.5, 0.0)]
    points = np.concatenate([np.asarray(c) + rng.uniform(0, 0.04, (8, 3)) for c in patches] + [floor])
    config = DenseConfig(support_cell_m=0.15, support_sight_cell_m=0.0)
    keep = keep_cells(points, np.array([[0.5, 0.5, -3.0]]), floor, config)
    assert keep.reshape(-1)[: 40].reshape(5, 8).all(axis=1).tolist() == [True, True, False, False, True]


def test_keep_cells_lets_far_surfaces_in_plain_view_through_and_keeps_ghosts_behind_a_pane_out():
    """Beyond the prior map: a wall 38 m on in plain view stays, though its cells are sparse (the taper) and no
    prior-map point is near; a ghost 5 m behind a pane 20 m on goes (the pane is in the dense map, the prior map
    has nothing there)."""
    rng = np.random.default_rng(4)
    far = _grid_wall(38.0, 2.0, 0.1)  # 4 voxels per 0.2 m cell: under 6, over the taper's 2 beyond 30 m
    pane = _grid_wall(20.0, 6.0)
    ghost = np.array([25.0, 0.0, 0.0]) + rng.uniform(0, 0.4, (40, 3))
    near = _grid_wall(3.0, 1.0) + [0, -5, 0]
    points = np.concatenate([far, pane + [0, 10, 0], ghost + [0, 10, 0], near])
    prior = near[::7]
    config = DenseConfig()
    keep = keep_cells(points, np.zeros((1, 3)), prior, config)
    parts = np.split(keep, np.cumsum([len(far), len(pane), len(ghost)]))
    assert parts[0].all() and parts[1].all() and not parts[2].any() and parts[3].all()
    assert not keep_cells(points, np.zeros((1, 3)), prior, DenseConfig(support_sight_cell_m=0.0))[: len(far)].any()


def test_compiled_line_of_sight_matches_a_plain_march():
    from lidarbench.pipeline.mapping.voxel_hash import sight_blocked

    rng = np.random.default_rng(5)
    occluders = rng.uniform(-5, 5, (300, 3))
    targets, origins = rng.uniform(-6, 6, (400, 3)), rng.uniform(-1, 1, (400, 3))
    cells = set(_cell_keys(occluders, 0.5))
    expected = []
    for t, o in zip(targets, origins, strict=True):
        length = np.linalg.norm(t - o)
        steps = np.arange(1, int(np.ceil((length * 0.9 - 0.3) / 0.25)) + 1) * 0.25
        steps = steps[steps < length * 0.9 - 0.3]
        expected.append(any(k in cells for k in _cell_keys(o + np.outer(steps / length, t - o), 0.5)))
    blocked = sight_blocked(targets, origins, occluders, 0.5, 0.1, 0.3)
    assert blocked.tolist() == expected and 0 < blocked.sum() < len(targets)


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
