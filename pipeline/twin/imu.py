"""IMU measurements consistent with the platform motion, in a mounted sensor's frame.

gyro = body angular rate of the sensor frame; accel = specific force R_ws^T (a_sensor - g), where the
sensor's acceleration includes the lever-arm terms of its offset from base_link. Each IMU has a
constant bias drawn once from the seed and white noise per sample; the realistic preset adds a bias random
walk (rate random walk) drawn from its own stream."""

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
    accel_bias: np.ndarray  # (3,) at the first sample
    gyro_walk: np.ndarray | None = None  # (N, 3) bias random walk added on top of gyro_bias (None: off)
    accel_walk: np.ndarray | None = None  # (N, 3)


@dataclass(frozen=True)
class BiasWalk:
    """Random-walk densities of the biases: gyro rad/s^2/sqrt(Hz), accel m/s^3/sqrt(Hz)."""

    gyro: float
    accel: float
    rng: np.random.Generator


def random_walk(density: float, n: int, dt: float, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) Wiener process starting at 0 with increments N(0, density^2 dt)."""
    steps = rng.normal(0.0, density * np.sqrt(dt), (n, 3))
    steps[0] = 0.0
    return np.cumsum(steps, axis=0)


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
    walk: BiasWalk | None = None,
) -> SimulatedImu:
    t = np.arange(phase, duration, 1.0 / rate_hz)
    gyro, accel = ideal_imu(motion, mount, t)
    gb = rng.normal(0, noise.gyro_bias_sigma, 3)
    ab = rng.normal(0, noise.accel_bias_sigma, 3)
    gyro = gyro + gb + rng.normal(0, noise.gyro_sigma, gyro.shape)
    accel = accel + ab + rng.normal(0, noise.accel_sigma, accel.shape)
    if walk is None:
        return SimulatedImu(t, gyro, accel, gb, ab)
    gw = random_walk(walk.gyro, len(t), 1.0 / rate_hz, walk.rng)
    aw = random_walk(walk.accel, len(t), 1.0 / rate_hz, walk.rng)
    return SimulatedImu(t, gyro + gw, accel + aw, gb, ab, gw, aw)
