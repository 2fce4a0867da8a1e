"""Still detection (IMU + odometry speed) and the odometry helpers it relies on."""

import numpy as np
import pytest
from lidarbench.pipeline.errors import ConfigError
from lidarbench.pipeline.mapping.config import MapConfig, StillConfig
from lidarbench.pipeline.mapping.odometry import Odometry
from lidarbench.pipeline.mapping.still import ImuSeries, detect_still, imu_quiet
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
    assert not imu_quiet(imu, StillConfig(accel_threshold=0.001)).any()
    noisy_gyro = ImuSeries(imu.stamps, imu.angular_velocity + 0.05, imu.linear_acceleration)
    assert not imu_quiet(noisy_gyro, StillConfig()).any()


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
