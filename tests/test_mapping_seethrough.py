"""Voxels seen through a surface (pipeline.mapping.seethrough): the voxel table's latest observer, the plane fitted
per cell, and the test itself on a sparse pane with a mirror ghost sheet behind it and a wall beside it."""

import numpy as np
from lidarbench.pipeline.mapping.config import SeeThroughConfig
from lidarbench.pipeline.mapping.seethrough import seen_through
from lidarbench.pipeline.mapping.voxel_hash import VoxelHash, cell_planes


def _add(table: VoxelHash, points: np.ndarray, observer: int) -> None:
    table.add(tuple(points[:, k] for k in range(3)), np.ones(len(points), dtype=bool),
              np.zeros(len(points), dtype=np.int64), np.eye(3)[None], np.zeros((1, 3)), observer=observer)  # fmt: skip


def test_voxel_hash_keeps_each_voxels_latest_observer_through_growth():
    rng = np.random.default_rng(0)
    first = rng.uniform(0, 4, (3000, 3))
    second = np.concatenate([first[:1000], rng.uniform(10, 14, (3000, 3))])  # a third seen again
    table = VoxelHash(0.1, capacity_bits=4)  # from 16 slots: it grows (rehashes) several times
    _add(table, first, 7)
    _add(table, second, 9)
    means, _ = table.means()
    observers = table.observers()
    assert len(observers) == len(means)
    keys = {tuple(k) for k in np.floor(first[:1000] / 0.1).astype(int)}
    again = np.array([tuple(k) in keys for k in np.floor(means / 0.1).astype(int)])
    assert (observers[again] == 9).all()
    assert (observers[~again & (means[:, 0] < 5)] == 7).all() and (observers[means[:, 0] > 5] == 9).all()


def test_cell_planes_match_numpy_per_cell():
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 3, (20_000, 2))
    points = np.c_[xy, 0.2 * xy[:, 0] + rng.normal(0, 0.01, len(xy)) + 0.5]  # a tilted floor with 1 cm noise
    planes = cell_planes(points, 1.0)
    for c in range(len(planes.counts)):
        mine = points[planes.of == c]
        assert planes.counts[c] == len(mine)
        assert np.allclose(planes.centres[c], mine.mean(axis=0), atol=1e-9)
        values, vectors = np.linalg.eigh(np.cov(mine.T, bias=True))
        assert np.allclose(planes.variances[c], values, atol=1e-9)
        assert abs(abs(planes.normals[c] @ vectors[:, 0]) - 1) < 1e-9
    expected = np.array([-0.2, 0.0, 1.0]) / np.hypot(0.2, 1.0)
    assert np.all(np.abs(np.abs(planes.normals @ expected) - 1) < 1e-3) and np.all(planes.flatness < 0.01)


def _sheet(x: float, y: tuple[float, float], z: tuple[float, float], step: float, keep: float,
           rng: np.random.Generator) -> np.ndarray:  # fmt: skip
    """Points on the plane at `x` over the y and z ranges, one every `step` m, each kept with chance `keep`."""
    gy, gz = np.meshgrid(np.arange(y[0], y[1], step), np.arange(z[0], z[1], step))
    points = np.c_[np.full(gy.size, x), gy.ravel(), gz.ravel()] + rng.normal(0, 0.005, (gy.size, 3))
    return points[rng.random(len(points)) < keep]


def test_what_is_seen_through_a_sparse_pane_is_dropped_and_what_is_beside_it_kept():
    rng = np.random.default_rng(2)
    # a pane 5.5 m from the observer (mid-cell: one 1 m cell deep) holding a return every ~0.15 m (most beams pass
    # it): its own 0.1 m cells are mostly empty, so only a fitted plane stops the line of sight
    pane = _sheet(5.5, (-2.0, 2.0), (-2.0, 2.0), 0.05, 0.12, rng)
    ghosts = _sheet(8.0, (-1.0, 1.0), (-1.0, 1.0), 0.02, 1.0, rng)  # seen through the pane
    near = _sheet(5.8, (1.2, 1.8), (1.2, 1.8), 0.05, 1.0, rng)  # 0.3 m behind it: the wall it is mounted on
    wall = _sheet(8.0, (4.5, 6.0), (-1.0, 1.0), 0.02, 1.0, rng)  # beside it: lines pass the pane's edge
    far = _sheet(60.0, (-4.0, 4.0), (-4.0, 4.0), 0.1, 1.0, rng)  # through the pane, beyond max_range_m
    parts = [pane, ghosts, near, wall, far]
    points = np.concatenate(parts)
    observers = np.zeros_like(points)
    dropped = seen_through(points, observers, SeeThroughConfig())
    bounds = np.cumsum([0] + [len(p) for p in parts])
    share = [dropped[a:b].mean() for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    assert share[1] == 1.0, "the ghost sheet behind the pane is kept"
    assert share[0] == share[2] == share[3] == share[4] == 0.0, share
    assert not seen_through(points, observers, SeeThroughConfig(enabled=False)).any()
    # seen from between the pane and the sheet, the same sheet is in plain view
    observers[bounds[1]:bounds[2]] = [6.5, 0.0, 0.0]
    assert not seen_through(points, observers, SeeThroughConfig())[bounds[1]:bounds[2]].any()
