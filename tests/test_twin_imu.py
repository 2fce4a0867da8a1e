"""IMU data integrate back to the truth; still periods are still; MOCAP and GNSS follow the truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from lidarbench.pipeline.bags.geodesy import geodetic_to_enu
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.twin import MotionConfig, NoiseConfig, SceneConfig, SimConfig, rebuild, simulate
from lidarbench.pipeline.twin.imu import ideal_imu, synthesize_imu
from lidarbench.pipeline.twin.motion import GRAVITY

QUICK_MOTION = MotionConfig(initial_still_s=0.5, ramp_s=0.5, stop_every_s=30.0)


def integrate_imu(
    t: np.ndarray,
    gyro: np.ndarray,
    accel: np.ndarray,
    rotation0: np.ndarray,
    position0: np.ndarray,
    velocity0: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Strapdown dead reckoning from an initial state (world frame, z up): returns rotations (N, 3, 3),
    positions (N, 3), velocities (N, 3) at the sample times. Trapezoidal in acceleration, midpoint in rate;
    the check that the twin's IMU data integrate back to its trajectory."""
    from scipy.spatial.transform import Rotation

    n = len(t)
    rot, pos, vel = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
    rot[0], pos[0], vel[0] = rotation0, position0, velocity0
    for k in range(n - 1):
        dt = t[k + 1] - t[k]
        rot[k + 1] = rot[k] @ Rotation.from_rotvec(0.5 * (gyro[k] + gyro[k + 1]) * dt).as_matrix()
        a0 = rot[k] @ accel[k] + GRAVITY
        a1 = rot[k + 1] @ accel[k + 1] + GRAVITY
        vel[k + 1] = vel[k] + 0.5 * (a0 + a1) * dt
        pos[k + 1] = pos[k] + vel[k] * dt + (2 * a0 + a1) / 6 * dt**2
    return rot, pos, vel


def _sensor_state(motion, mount, t0):
    k = motion.kinematics(np.array([t0]))
    r_wb, p_wb, v_wb, w_b = k.rotation[0], k.position[0], k.velocity[0], k.omega_body[0]
    lever = mount[:3, 3]
    return r_wb @ mount[:3, :3], p_wb + r_wb @ lever, v_wb + r_wb @ np.cross(w_b, lever)


def _rotation_error_deg(a, b):
    c = (np.trace(a.T @ b) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


@pytest.mark.parametrize("key", ["OS0", "OS1", "Avia", "Hori"])
def test_imu_integrates_back_to_truth(key):
    """Dead reckoning over 1 s of turning, forest motion (terrain pitch/roll, sway) from the truth state."""
    config = SimConfig(scene=SceneConfig("forest", seed=1), duration_s=12.0, seed=1, sensors=(key,))
    _, motion, mounts = rebuild(config)
    mount = mounts[key].matrix
    rate = 200.0 if key in ("Avia", "Hori") else 100.0
    imu = synthesize_imu(motion, mount, rate, 12.0, 0.0, NoiseConfig(), np.random.default_rng(2))
    sel = (imu.t >= 7.0) & (imu.t <= 8.0)
    t = imu.t[sel]
    assert np.linalg.norm(motion.kinematics(t).velocity, axis=1).min() > 0.5
    r0, p0, v0 = _sensor_state(motion, mount, t[0])
    rot, pos, _ = integrate_imu(t, imu.gyro[sel] - imu.gyro_bias, imu.accel[sel] - imu.accel_bias, r0, p0, v0)
    r1, p1, _ = _sensor_state(motion, mount, t[-1])
    assert np.linalg.norm(pos[-1] - p1) < 0.01
    assert _rotation_error_deg(rot[-1], r1) < 0.1
    # without the lever arm and rotation into the sensor frame, the same integration is far off
    rot_b, pos_b, _ = integrate_imu(t, imu.gyro[sel] @ mount[:3, :3].T, imu.accel[sel], r0, p0, v0)
    assert np.linalg.norm(pos_b[-1] - p1) > 0.03


def test_still_start_is_still():
    """The first 10 s are still (the paper's stationary window), then stop-and-go with 2-5 s stops."""
    config = SimConfig(scene=SceneConfig("indoor_lab", seed=0), duration_s=60.0)
    _, motion, mounts = rebuild(config)
    still = motion.profile.still_intervals(60.0)
    assert still[0] == (0.0, 10.0) and len(still) >= 3
    assert all(2.0 <= b - a <= 5.0 + 1e-9 for a, b in still[1:-1])
    assert SimConfig(duration_s=8.0).motion.initial_still_s == 10.0
    t = np.linspace(0.0, 10.0, 400)
    k = motion.kinematics(t)
    assert np.ptp(k.position, axis=0).max() == 0.0 and np.abs(k.omega_body).max() == 0.0
    gyro, accel = ideal_imu(motion, mounts["Avia"].matrix, t)
    assert np.abs(gyro).max() < 1e-12 and np.allclose(np.linalg.norm(accel, axis=1), 9.80665)
    speed = np.linalg.norm(motion.kinematics(np.linspace(0, 60, 6000)).velocity, axis=1)
    assert 0.5 <= speed.max() <= 1.0  # pushed-cart speed


def test_imu_mocap_gnss_in_the_bag(tmp_path):
    """The bag's IMU, MOCAP and GNSS messages agree with the truth (units, frames, stamps)."""
    config = SimConfig(
        scene=SceneConfig("road", seed=2), duration_s=3.0, seed=2, sensors=("Avia", "OS0"),
        resolution="512x10", mocap=True, motion=QUICK_MOTION, ouster_images=False,
    )  # fmt: skip
    res = simulate(config, tmp_path)
    derived = json.loads(res.config.read_text())["derived"]
    _, motion, mounts = rebuild(SimConfig.from_dict(json.loads(res.config.read_text())["config"]))
    with open_bag(res.bag) as bag:
        imu = list(bag.frames(["Avia"], roles=("imu",)))
        assert len(imu) == pytest.approx(3.0 * 200, abs=2)
        t = np.array([f.stamp for f in imu]) - config.start_time
        accel_g = np.array([f.linear_acceleration for f in imu])
        gyro = np.array([f.angular_velocity for f in imu])
        assert imu[0].frame_id == mounts["Avia"].frame_id and imu[0].orientation_xyzw is None
        assert derived["imu"]["Avia"]["accel_unit"] == "g"
        true_gyro, true_accel = ideal_imu(motion, mounts["Avia"].matrix, t)
        assert np.abs(gyro - derived["imu"]["Avia"]["gyro_bias"] - true_gyro).max() < 6 * config.noise.gyro_sigma
        accel = accel_g * 9.80665 - derived["imu"]["Avia"]["accel_bias"]
        assert np.abs(accel - true_accel).max() < 6 * config.noise.accel_sigma
        poses = list(bag.frames(["MOCAP"], roles=("pose",)))
        assert len(poses) == pytest.approx(3.0 * 120, abs=2)
        tm = np.array([p.stamp for p in poses]) - config.start_time
        _, truth = motion.poses(tm)
        assert np.abs(np.array([p.position for p in poses]) - truth).max() < 0.005
        fixes = list(bag.frames(["GNSS"], roles=("fix",)))
        assert len(fixes) == pytest.approx(3.0 * 5, abs=1)
        lat = np.array([[f.latitude, f.longitude, f.altitude] for f in fixes])
        assert np.allclose(lat[:, :2], [60.45, 22.28], atol=0.01)
        enu = geodetic_to_enu(lat[:, 0], lat[:, 1], lat[:, 2], config.gnss_origin)
        _, truth = motion.poses(np.array([f.stamp for f in fixes]) - config.start_time)
        assert np.abs(enu - truth)[:, :2].max() < 0.08 and np.abs(enu - truth)[:, 2].max() < 0.15
