"""IMU measurements consistent with the platform motion, in a mounted sensor's frame.

gyro = body angular rate of the sensor frame; accel = specific force R_ws^T (a_sensor - g), where the
sensor's acceleration includes the lever-arm terms of its offset from base_link. Each IMU has a
constant bias drawn once from the seed and white noise per sample."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.twin.config import NoiseConfig
from lidarbench.pipeline.twin.motion import GRAVITY, Motion


@dataclass(frozen=True)
class SimulatedImu:
    """The samples a twin IMU publishes, with the biases drawn for it (the simulator's side; what a bag reader
    returns is pipeline.bags.frames.ImuSeries)."""

    t: np.ndarray  # (N,) simulation time
    gyro: np.ndarray  # (N, 3) rad/s
    accel: np.ndarray  # (N, 3) m/s^2
    gyro_bias: np.ndarray  # (3,)
    accel_bias: np.ndarray  # (3,)


def ideal_imu(motion: Motion, mount: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free (gyro, specific force) of the frame mounted at `mount` (sensor -> base_link)."""
    k = motion.kinematics(t)
    alpha = motion.angular_acceleration(t)
    lever = mount[:3, 3]
    w = k.omega_body
    lever_acc_body = np.cross(alpha, lever) + np.cross(w, np.cross(w, lever))
    acc_world = k.acceleration + np.einsum("nij,nj->ni", k.rotation, lever_acc_body)
    r_bs = mount[:3, :3]
    specific_body = np.einsum("nji,nj->ni", k.rotation, acc_world - GRAVITY)
    return w @ r_bs, specific_body @ r_bs


def synthesize_imu(
    motion: Motion,
    mount: np.ndarray,
    rate_hz: float,
    duration: float,
    phase: float,
    noise: NoiseConfig,
    rng: np.random.Generator,
) -> SimulatedImu:
    t = np.arange(phase, duration, 1.0 / rate_hz)
    gyro, accel = ideal_imu(motion, mount, t)
    gb = rng.normal(0, noise.gyro_bias_sigma, 3)
    ab = rng.normal(0, noise.accel_bias_sigma, 3)
    gyro = gyro + gb + rng.normal(0, noise.gyro_sigma, gyro.shape)
    accel = accel + ab + rng.normal(0, noise.accel_sigma, accel.shape)
    return SimulatedImu(t, gyro, accel, gb, ab)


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
    used to check that the twin's IMU data integrate back to its trajectory."""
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
