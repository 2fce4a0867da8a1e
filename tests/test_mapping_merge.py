"""GICP merge of submaps against the growing map, from perturbed rough poses."""

from dataclasses import replace

import numpy as np
import pytest
from lidarbench.pipeline.errors import MappingError
from lidarbench.pipeline.geometry import invert
from lidarbench.pipeline.mapping.config import MergeConfig
from lidarbench.pipeline.mapping.merge import merge_submaps
from lidarbench.pipeline.mapping.odometry import frame_xyz
from lidarbench.pipeline.mapping.still import StillPeriod
from lidarbench.pipeline.mapping.submaps import Submap
from mapping_synthetic import cone_frame, room_mesh, scene_of
from scipy.spatial.transform import Rotation


def pose(x: float, y: float, yaw_deg: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    m[:3, 3] = [x, y, 0.0]
    return m


def still_submap(scene, at: np.ndarray, rough: np.ndarray, index: int, frames: int = 8) -> Submap:
    rng = np.random.default_rng(index)
    still = [(0.0, 1.0, np.zeros(3), 0.0)]
    parts = [frame_xyz(cone_frame(scene, 0.1 * i, still, at, rng).points)[0] for i in range(frames)]
    pts = np.concatenate(parts)
    return Submap(StillPeriod(index, index + 0.5), rough, pts, frames, len(pts))


def angle_deg(m: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(m[:3, :3]).as_rotvec())))


@pytest.fixture(scope="module")
def scene():
    return scene_of(room_mesh())


def test_merge_recovers_perturbed_rough_poses(scene):
    truths = [pose(0, 0, 0), pose(0.8, 0.3, 25), pose(-0.3, 0.4, -15)]
    errors = [np.eye(4), pose(0.06, -0.04, 2.0), pose(-0.05, 0.07, -2.5)]
    submaps = [still_submap(scene, t, e @ t, i) for i, (t, e) in enumerate(zip(truths, errors, strict=True))]
    merged = merge_submaps(submaps, MergeConfig())
    assert len(merged.placements) == 3
    for placement, truth in zip(merged.placements, truths, strict=True):
        delta = invert(truth) @ placement.pose
        assert np.linalg.norm(delta[:3, 3]) < 0.005
        assert angle_deg(delta) < 0.1
        assert placement.fitness > 0.5  # views overlap only partly
    assert len(merged.points) == sum(len(s.points) for s in submaps)
    # the first submap fixes the frame: it is left where its rough pose put it
    assert np.array_equal(merged.placements[0].pose, submaps[0].rough_pose)


def test_a_submap_that_does_not_overlap_scores_low(scene):
    first = still_submap(scene, pose(0, 0, 0), pose(0, 0, 0), 0)
    rng = np.random.default_rng(5)
    stray = Submap(StillPeriod(2, 3), pose(30, 30, 0), rng.uniform(-1, 1, (5000, 3)), 1, 5000)
    merged = merge_submaps([first, stray], MergeConfig())
    assert merged.placements[1].fitness < 0.1
    assert not merged.placements[1].merged  # left out rather than placed blindly at its rough pose
    assert len(merged.points) == len(first.points)


def test_no_submaps_is_an_error():
    with pytest.raises(MappingError, match="no submaps"):
        merge_submaps([], MergeConfig())


def test_a_submap_moved_beyond_the_odometry_drift_is_left_out(scene):
    """GICP may correct a rough pose by what odometry can have drifted over the path between the submaps
    (MergeConfig.max_correction_m + max_correction_per_m * metres travelled): the same 0.8 m error is corrected
    after 60 m of path and refused after 1 m, where it can only be GICP sliding along a repetitive structure."""
    truth = pose(0.8, 0.3, 25)
    first = still_submap(scene, pose(0, 0, 0), pose(0, 0, 0), 0)
    second = still_submap(scene, truth, pose(-0.8, 0.0, 0.0) @ truth, 1)
    far = merge_submaps([first, replace(second, travelled_m=60.0)], MergeConfig())
    delta = invert(truth) @ far.placements[1].pose
    assert far.placements[1].merged and np.linalg.norm(delta[:3, 3]) < 0.005
    assert far.placements[1].reach_m == pytest.approx(0.5 + 0.02 * 60.0)
    assert far.placements[1].moved_m == pytest.approx(0.8, abs=0.05)
    near = merge_submaps([first, replace(second, travelled_m=1.0)], MergeConfig())
    assert not near.placements[1].merged and near.placements[1].moved_m > near.placements[1].reach_m
    assert len(near.points) == len(first.points)
