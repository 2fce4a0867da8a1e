"""The compiled mapping kernels (pipeline/mapping/kernels.py) against the numpy / scipy answers they replace."""

from __future__ import annotations

import numpy as np
from lidarbench.pipeline.mapping.kernels import PointGrid, finite_returns, transform
from scipy.spatial import cKDTree


def _surface_and_queries(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A noisy 6 x 4 m wall with a dense patch (points of very different density, as an Avia map), and queries
    near it, far from it and outside its bounding box."""
    wall = np.column_stack([rng.uniform(0, 6, 20_000), rng.uniform(0, 4, 20_000), rng.normal(0, 0.01, 20_000)])
    patch = np.column_stack([rng.uniform(1, 1.5, 20_000), rng.uniform(1, 1.5, 20_000), rng.normal(0, 0.01, 20_000)])
    queries = np.column_stack([rng.uniform(-1, 7, 30_000), rng.uniform(-1, 5, 30_000), rng.uniform(-0.4, 0.4, 30_000)])
    return np.concatenate([wall, patch]), queries


def test_any_within_is_the_k_d_tree_answer() -> None:
    points, queries = _surface_and_queries(np.random.default_rng(3))
    d, _ = cKDTree(points).query(queries, k=1, distance_upper_bound=0.1)
    for cell in (0.1, 0.25):  # the radius may be smaller than the cell
        near = PointGrid.of(points, cell).any_within(queries, 0.1)
        assert np.array_equal(near, np.isfinite(d))
    assert 0.05 < np.isfinite(d).mean() < 0.95  # both answers occur
    assert not PointGrid.of(np.empty((0, 3)), 0.1).any_within(queries[:5], 0.1).any()


def test_touches_keeps_every_query_within_a_cell_of_a_point() -> None:
    points, queries = _surface_and_queries(np.random.default_rng(4))
    d, _ = cKDTree(points).query(queries, k=1)
    touched = PointGrid.of(points, 0.2).touches(queries)
    assert touched[d < 0.2].all()
    assert not touched[d > 0.2 * 2 * np.sqrt(3)].any()


def test_transform_and_finite_returns_match_numpy() -> None:
    rng = np.random.default_rng(5)
    xyz = rng.normal(0, 10, (1000, 3))
    pose = np.eye(4)
    pose[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    pose[:3, 3] = [1.0, -2.0, 0.5]
    assert np.allclose(transform(xyz, pose), xyz @ pose[:3, :3].T + pose[:3, 3], atol=1e-12)

    cloud = np.zeros(6, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("time", "<f4")])
    cloud["x"] = [1.0, np.nan, 0.0, 2.0, np.inf, -3.0]
    cloud["y"] = [0.5, 1.0, 0.0, 0.0, 1.0, 0.0]
    cloud["time"] = [0.0, 0.01, 0.02, 0.03, 0.04, 0.05]
    out, times = finite_returns(cloud["x"], cloud["y"], cloud["z"], cloud["time"])
    assert out.dtype == np.float64 and out.tolist() == [[1.0, 0.5, 0.0], [2.0, 0.0, 0.0], [-3.0, 0.0, 0.0]]
    assert np.allclose(times, [0.0, 0.03, 0.05])


def test_behind_neighbours_finds_returns_behind_a_pane_not_at_depth_edges() -> None:
    """One beam row of 40 columns: a wall at 3 m with a far return at column 10 (a mirror ghost, its neighbours on
    the wall), a step to a far wall from column 25 on (a depth edge: half the neighbours there are far) and a
    drop-out at column 5; the row wraps around (column 0 neighbours column 39). Then a window: only the pane
    and a ghost return, every other beam goes through to nothing."""
    from lidarbench.pipeline.mapping.kernels import behind_neighbours

    ranges = np.full(40, 3.0)
    ranges[10] = 5.0  # ghost
    ranges[25:] = 8.0  # depth edge: 25..39 far, their left neighbours near
    ranges[0] = 8.2  # wrapped: its left neighbours (36..39) on the far wall, its right ones near
    valid = np.ones(40, dtype=bool)
    valid[5] = False
    r2 = ranges**2
    # at least 60 % of the valid returns within 4 columns nearer by 0.3 m + 3 %
    assert list(np.flatnonzero(behind_neighbours(r2, valid, 1, 40, 4, 0.3, 0.03, 0.6))) == [10]
    two = r2.copy()
    two[11] = 5.0**2  # a second ghost beside the first: 7 of 8 neighbours still nearer
    assert list(np.flatnonzero(behind_neighbours(two, valid, 1, 40, 4, 0.3, 0.03, 0.6))) == [10, 11]
    assert not behind_neighbours(two, valid, 1, 40, 2, 0.3, 0.03, 1.0)[10:12].any()  # "every neighbour": no longer

    window = np.zeros(40, dtype=bool)
    window[[20, 22, 24]] = True  # pane, ghost, pane
    far = np.where(np.arange(40) == 22, 9.0, 3.0) ** 2
    assert list(np.flatnonzero(behind_neighbours(far, window, 1, 40, 2, 0.3, 0.03, 0.6))) == [22]


def test_behind_neighbours_keeps_a_far_surface_that_goes_on_along_the_next_beams() -> None:
    """Five beam rows of 40 columns, near trunks at 4 m everywhere but a gap at columns 19-20 through which a far
    trunk at 20 m is seen on rows 1-3 (its returns have the ones above or below at its range), and a lone ghost at
    9 m at row 2, column 5. The row test flags both; with the exemption (2 similar of the 6 on the beams above and
    below) only the ghost."""
    from lidarbench.pipeline.mapping.kernels import behind_neighbours

    ranges = np.full((5, 40), 4.0)
    ranges[1:4, 19:21] = 20.0
    ranges[2, 5] = 9.0
    r2 = (ranges**2).ravel()
    valid = np.ones(200, dtype=bool)
    trunk = {r * 40 + c for r in (1, 2, 3) for c in (19, 20)}
    ghost = 2 * 40 + 5
    flagged = set(np.flatnonzero(behind_neighbours(r2, valid, 5, 40, 4, 0.3, 0.03, 0.6)).tolist())
    assert flagged == trunk | {ghost}
    assert np.flatnonzero(behind_neighbours(r2, valid, 5, 40, 4, 0.3, 0.03, 0.6, 2)).tolist() == [ghost]
    # a trunk one column wide: its middle return has the beams above and below, its ends only one of them
    thin = ranges.copy()
    thin[1:4, 20] = 4.0
    flagged_thin = behind_neighbours((thin**2).ravel(), valid, 5, 40, 4, 0.3, 0.03, 0.6, 2)
    assert not flagged_thin[2 * 40 + 19] and flagged_thin[1 * 40 + 19] and flagged_thin[3 * 40 + 19]
    # three ghosts side by side on one beam: each has the others on its own row, none above or below
    streak = ranges.copy()
    streak[2, 4:7] = 9.0
    flagged_streak = behind_neighbours((streak**2).ravel(), valid, 5, 40, 4, 0.3, 0.03, 0.6, 2)
    assert flagged_streak[2 * 40 + 4 : 2 * 40 + 7].all()


def test_behind_image_finds_points_behind_what_another_lidar_saw() -> None:
    """A range image of a wall 4 m in front of the lidar along +x with a window (no returns) in it: a point 6 m
    out through the wall is behind it, one 6 m out through the window and one on the wall are not."""
    from lidarbench.pipeline.mapping.kernels import behind_image

    image = np.full((16, 64), 4.0, dtype=np.float32)
    image[6:10, 30:34] = np.inf  # the window, straight ahead (azimuth 0 is column 32)
    points = np.array([[6.0 * np.cos(0.5), 6.0 * np.sin(0.5), 0.0], [6.0, 0.0, 0.0], [4.0, 0.0, 0.0]])
    behind = behind_image(points, np.zeros(3), np.eye(3), image, -0.8, 0.1, 1, 0.3, 0.03, 0.6)
    assert list(behind) == [True, False, False]
