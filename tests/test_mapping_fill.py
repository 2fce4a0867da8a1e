"""The OS0 fill's guards: a registration off its prior is left out, a lone frame cannot add a ghost surface."""

import numpy as np
from lidarbench.pipeline.mapping.config import FillConfig, MapConfig
from lidarbench.pipeline.mapping.fill import check_registration, consensus
from scipy.spatial.transform import Rotation


def pose(x: float, yaw_deg: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    m[:3, 3] = [x, 0.0, 0.0]
    return m


def test_check_measures_correction_from_the_prior() -> None:
    guess = pose(2.0, 30.0)
    check = check_registration(guess, guess @ pose(0.25, 1.5), inliers=600, source_size=1000)
    assert abs(check.correction_m - 0.25) < 1e-9
    assert abs(check.correction_deg - 1.5) < 1e-6
    assert abs(check.inlier_fraction - 0.6) < 1e-12
    assert check.accepted(FillConfig())


def test_check_rejects_slides_turns_and_few_inliers() -> None:
    config = FillConfig(min_inlier_fraction=0.5, max_correction_m=0.3, max_correction_deg=2.0)
    guess = pose(-1.0, -45.0)
    assert not check_registration(guess, guess @ pose(0.5, 0.0), 900, 1000).accepted(config)
    assert not check_registration(guess, guess @ pose(0.0, 5.0), 900, 1000).accepted(config)
    assert not check_registration(guess, guess, 300, 1000).accepted(config)
    assert check_registration(guess, guess, 500, 1000).accepted(config)


def test_check_rejects_a_keyframe_off_the_avia_surfaces_it_overlaps() -> None:
    config = FillConfig()
    guess = pose(1.0, 10.0)
    rng = np.random.default_rng(4)
    on = np.abs(rng.normal(0, 0.012, 2000))  # a keyframe on the Avia walls (2 cm noise, voxel-averaged)
    off = on + 0.06  # the same keyframe 6 cm off them
    far = np.full(2000, np.inf)  # nothing near the Avia map: no residual test
    assert check_registration(guess, guess, 900, 1000, on).accepted(config)
    check = check_registration(guess, guess, 900, 1000, off)
    assert check.overlap == 2000 and abs(check.residual_m - np.median(off)) < 1e-12
    assert not check.accepted(config)
    assert check_registration(guess, guess, 900, 1000, far).accepted(config)
    few = np.concatenate([off[:50], far[:1950]])  # too few points near the Avia map to judge
    assert check_registration(guess, guess, 900, 1000, few).accepted(config)


def test_consensus_drops_a_lone_frame_and_keeps_shared_surfaces() -> None:
    rng = np.random.default_rng(3)
    wall = np.column_stack([np.full(400, 5.1), rng.uniform(-2, 2, 400), rng.uniform(0, 2, 400)])
    frames = [wall + rng.normal(0, 0.01, wall.shape) for _ in range(3)]
    ghost = wall + np.array([0.0, 0.0, 7.0])  # one frame placed wrongly
    kept = consensus([*frames, ghost], voxel=0.2, min_views=2)
    assert kept[:, 2].max() < 2.5  # nothing of the ghost
    assert len(kept) > 0.95 * 1200  # the wall seen by three frames stays (edge voxels may lose a few)
    assert len(consensus([*frames, ghost], voxel=0.2, min_views=1)) == 1600
    assert len(consensus([], voxel=0.2, min_views=2)) == 0


def test_fill_guards_load_from_json() -> None:
    config = MapConfig.from_dict({"fill": {"min_views": 3, "max_correction_m": 0.2}})
    assert config.fill.min_views == 3 and config.fill.max_correction_m == 0.2
