"""Still detection (IMU against its own noise floor + odometry glide veto) and the odometry helpers it relies on;
synthetic IMU series, and one short realistic-preset twin against its own still intervals."""

from dataclasses import replace

import numpy as np
import pytest
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.errors import ConfigError
from lidarbench.pipeline.geometry import pose_matrices
from lidarbench.pipeline.mapping.config import MapConfig, StillConfig
from lidarbench.pipeline.mapping.odometry import Odometry, run_odometry
from lidarbench.pipeline.mapping.report import compare
from lidarbench.pipeline.mapping.sources import bag_extrinsics, read_imu
from lidarbench.pipeline.mapping.still import ImuSeries, detect_still, imu_quiet, imu_thresholds
from lidarbench.pipeline.mapping.twin_checks import sim_still_intervals, still_interval_coverage
from lidarbench.pipeline.mapping.write import poses_trajectory
from lidarbench.pipeline.trajectory import Trajectory, read_trajectory
from lidarbench.pipeline.twin import MotionConfig, SceneConfig, SimConfig
from mapping_synthetic import TWO_MOVES, imu_of, pose_at


def truth_odometry(motion, duration: float, jitter: float = 0.0, seed: int = 3) -> Odometry:
    rng = np.random.default_rng(seed)
    stamps = np.arange(0.0, duration, 0.1)
    poses = np.array([pose_at(t, motion) for t in stamps])
    poses[:, :3, 3] += rng.normal(0, jitter, (len(stamps), 3))
    return Odometry(stamps, poses)


def test_still_periods_match_the_motion_profile():
    duration = 9.0
    imu = imu_of(TWO_MOVES, duration, accel_sigma=0.02)
    odo = truth_odometry(TWO_MOVES, duration, jitter=0.005)
    periods = detect_still(imu, odo, StillConfig())
    truth = [(0.0, 2.0), (3.5, 5.5), (7.0, 9.0)]
    assert len(periods) == 3
    for p, (a, b) in zip(periods, truth, strict=True):
        assert a - 0.01 <= p.start and p.stop <= b + 0.01  # never inside the motion
        assert p.duration > 0.5 * (b - a)  # and most of each still interval is found


def test_a_rotation_in_place_is_not_still():
    motion = [(2.0, 3.5, np.zeros(3), np.deg2rad(20.0))]
    imu = imu_of(motion, 6.0)
    odo = truth_odometry(motion, 6.0)
    periods = detect_still(imu, odo, StillConfig())
    for p in periods:
        assert p.stop < 2.0 + 0.01 or p.start > 3.5 - 0.01


def test_imu_thresholds_are_settings():
    imu = imu_of([], 4.0, accel_sigma=0.02)
    assert imu_quiet(imu, StillConfig()).all()
    assert not imu_quiet(imu, StillConfig(accel_threshold=0.001, noise_factor=0.0)).any()
    noisy_gyro = ImuSeries(imu.stamps, imu.angular_velocity + 0.05, imu.linear_acceleration)
    assert not imu_quiet(noisy_gyro, StillConfig()).any()  # more than the largest bias taken off


def test_thresholds_rise_to_the_imus_own_noise_floor():
    imu = imu_of(TWO_MOVES, 9.0, accel_sigma=0.1, gyro_sigma=0.01)  # 5x the twin's white noise
    found = imu_thresholds(imu, StillConfig())
    assert found.accel_noise == pytest.approx(0.1, rel=0.15) and found.gyro_noise == pytest.approx(0.01, rel=0.15)
    assert found.accel_deviation > StillConfig().accel_threshold
    assert not imu_quiet(imu, StillConfig(noise_factor=0.0))[: 2 * 200].mean() > 0.5  # fixed thresholds: lost
    periods = detect_still(imu, None, StillConfig())
    assert len(periods) == 3  # the floor keeps every still period, and the moves are still seen
    for p, (a, b) in zip(periods, [(0.0, 2.0), (3.5, 5.5), (7.0, 9.0)], strict=True):
        assert a - 0.01 <= p.start and p.stop <= b + 0.01 and p.duration > 0.7 * (b - a)


def test_a_constant_gyro_bias_is_taken_off():
    imu = imu_of(TWO_MOVES, 9.0)
    bias = np.array([0.018, -0.018, 0.018])  # |bias| 0.031 rad/s, over gyro_threshold
    biased = ImuSeries(imu.stamps, imu.angular_velocity + bias, imu.linear_acceleration)
    assert imu_thresholds(biased, StillConfig()).gyro_bias == pytest.approx(tuple(bias), abs=1e-3)
    unbiased = detect_still(imu, None, StillConfig())
    assert len(unbiased) == 3
    ends = [t for p in detect_still(biased, None, StillConfig()) for t in (p.start, p.stop)]
    assert ends == pytest.approx([t for p in unbiased for t in (p.start, p.stop)], abs=0.05)
    assert detect_still(biased, None, StillConfig(max_gyro_bias=0.0)) == []


def test_odometry_motion_vetoes_a_quiet_imu():
    imu = imu_of([], 6.0)
    motion = [(2.0, 4.0, np.array([1.0, 0.0, 0.0]), 0.0)]
    odo = truth_odometry(motion, 6.0)
    periods = detect_still(imu, odo, StillConfig())
    assert len(periods) == 2
    # worst case: this IMU sees nothing of the glide, so only the odometry (median of 5 frames, speed over
    # 1 s, robust to a corridor's scan-matching jitter) ends the periods; they may reach a few cm into the
    # smooth start and end of the glide, where a real IMU already sees the acceleration
    moved = [np.linalg.norm(pose_at(t, motion)[:3, 3] - pose_at(2.0 if t < 3 else 4.0, motion)[:3, 3])
             for t in (periods[0].stop, periods[1].start)]
    assert max(moved) < 0.05


def test_an_odometry_oscillating_about_a_still_platform_does_not_veto():
    # deskewed KISS-ICP on the 15 s realistic indoor twin (seed 301) swung +-1 m in z at up to 1.4 m/s while
    # the cart stood and the IMU saw nothing; the speed-only veto cut that still interval to 75 %
    imu = imu_of([], 6.0)
    odo = truth_odometry([], 6.0)
    swing = 0.02 * np.exp(odo.stamps) * np.sin(2 * np.pi * 1.3 * odo.stamps)  # growing to 8 m/s
    odo.poses[:, 2, 3] += np.clip(swing, -1.0, 1.0)
    assert odo.robust_speed(1.0, 5).max() > 1.0
    periods = detect_still(imu, odo, StillConfig())
    assert len(periods) == 1 and periods[0].duration > 5.5


def test_a_slow_glide_in_jittery_odometry_still_vetoes():
    imu = imu_of([], 9.0)  # blind to the glide
    motion = [(3.0, 6.0, np.array([1.2, 0.0, 0.0]), 0.0)]  # 0.4 m/s on average, 0.63 m/s at its peak
    odo = truth_odometry(motion, 9.0, jitter=0.03)
    periods = detect_still(imu, odo, StillConfig())
    assert len(periods) == 2 and periods[0].stop < 3.6 and periods[1].start > 5.4


def test_scan_matching_jitter_of_a_still_platform_does_not_veto():
    imu = imu_of([], 6.0)
    odo = truth_odometry([], 6.0, jitter=0.03)  # a corridor's along-track odometry noise while standing
    periods = detect_still(imu, odo, StillConfig())
    assert len(periods) == 1 and periods[0].duration > 5.5


def test_robust_speed_of_constant_motion():
    stamps = np.arange(0.0, 5.0, 0.1)
    poses = np.tile(np.eye(4), (len(stamps), 1, 1))
    poses[:, 0, 3] = 0.7 * stamps
    assert Odometry(stamps, poses).robust_speed(1.0, 5)[5:-5] == pytest.approx(0.7, abs=1e-9)


def test_velocities_of_constant_motion():
    stamps = np.arange(0.0, 5.0, 0.1)
    poses = np.tile(np.eye(4), (len(stamps), 1, 1))
    poses[:, 0, 3] = 0.7 * stamps
    lin, ang = Odometry(stamps, poses).velocities(0.5)
    assert lin == pytest.approx(np.full(len(stamps), 0.7), abs=1e-9)
    assert np.abs(ang).max() < 1e-9


def test_config_round_trip_and_unknown_keys():
    config = MapConfig()
    config.still.accel_threshold = 0.01
    again = MapConfig.from_dict(config.to_dict())
    assert again == config
    with pytest.raises(ConfigError, match="config: still: unknown setting 'acel_threshold'; StillConfig accepts: "):
        MapConfig.from_dict({"still": {"acel_threshold": 0.1}})


# realism="real" (clock offsets, IMU bias random walk, a cart that vibrates while standing, people, glass): still
# 2.2 s from the start and 2.2 s after a 2.5-2.8 s drive at 0.5 m/s, then moving again
REAL_TWIN = SimConfig(
    scene=SceneConfig("indoor_lab", seed=4), duration_s=9.0, seed=4, sensors=("OS0", "Avia"), resolution="512x10",
    ouster_images=False, realism="real",
    motion=MotionConfig(initial_still_s=2.2, stop_every_s=2.0, stop_duration_s=(2.2, 2.2), ramp_s=1.0, speed_mps=0.5),
)  # fmt: skip


def test_still_intervals_of_a_realistic_twin(twin_factory):
    twin = twin_factory(REAL_TWIN)
    config = MapConfig()
    with open_bag(twin.bag) as bag:
        manifest = bag.manifest
        spin = manifest.sensor(config.spinning).name
        extrinsic = bag_extrinsics(twin.bag, manifest, None).matrix(manifest, spin)
        odometry = run_odometry(bag.frames([spin]), extrinsic, config.odometry, None, total=bag.count(spin))
        imu = read_imu(bag, config.imu)
    truth = sim_still_intervals(twin.bag)
    assert [round(b - a, 2) for a, b in truth] == [2.2, 2.2]
    periods = detect_still(imu, odometry, config.still)
    cover = still_interval_coverage(truth, periods)
    assert cover["found"] == 2, cover  # each at >= 90 % of its length
    table = np.loadtxt(twin.trajectory)
    for p in periods:
        # never into the motion: at most the ramp's first 0.25 s (the IMU window), where the cart has moved < 1 mm
        assert any(a - 0.01 <= p.start and p.stop <= b + 0.25 for a, b in truth), (p, truth)
        inside = table[(table[:, 0] >= p.start) & (table[:, 0] <= p.stop), 1:4]
        assert np.linalg.norm(inside - inside[0], axis=1).max() < 0.003


def test_odometry_on_every_other_frame_interpolates_the_rest(twin_factory):
    twin = twin_factory(REAL_TWIN)
    config = MapConfig()
    with open_bag(twin.bag) as bag:
        manifest = bag.manifest
        spin = manifest.sensor(config.spinning).name
        extrinsic = bag_extrinsics(twin.bag, manifest, None).matrix(manifest, spin)
        total = bag.count(spin)
        every = run_odometry(bag.frames([spin]), extrinsic, config.odometry, None, total=total)
        strided = run_odometry(bag.frames([spin]), extrinsic, replace(config.odometry, frame_stride=2), None,
                               total=total)  # fmt: skip
        imu = read_imu(bag, config.imu)
    assert np.array_equal(strided.stamps, every.stamps)  # a pose at every frame, the last one registered
    skipped = strided.stamps[1:-1:2]
    registered = Odometry(strided.stamps[::2], strided.poses[::2])
    assert np.allclose([registered.interpolate(t) for t in skipped], strided.poses[1:-1:2])
    truth = read_trajectory(twin.trajectory, "tum").trajectory
    # KISS-ICP itself drifts ~5 cm over this 9 s indoor run (45 mm RMSE); every other frame adds at most a cm or so
    assert _drift_rmse(strided, truth) <= 1.3 * _drift_rmse(every, truth) + 0.01
    cover = still_interval_coverage(sim_still_intervals(twin.bag), detect_still(imu, strided, config.still))
    assert cover["found"] == 2, cover


def _drift_rmse(odometry: Odometry, truth: Trajectory) -> float:
    """Translation RMSE of the odometry against the twin's truth, both starting from the truth's first pose."""
    i = int(np.abs(truth.stamps - odometry.stamps[0]).argmin())
    start = np.asarray(pose_matrices(truth.positions[i : i + 1], truth.quaternions[i : i + 1])).reshape(4, 4)
    return compare(truth, poses_trajectory(odometry.stamps, odometry.poses, "odometry"), start)[0]["translation_rmse_m"]
