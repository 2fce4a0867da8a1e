"""Still periods of the platform: quiet IMU and a non-moving odometry (Algorithm 1's condition)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.bags.frames import ImuSeries
from lidarbench.pipeline.mapping.config import StillConfig
from scipy.ndimage import maximum_filter1d, uniform_filter1d


@dataclass(frozen=True)
class StillPeriod:
    start: float
    stop: float

    @property
    def duration(self) -> float:
        return self.stop - self.start

    def contains(self, t: np.ndarray | float) -> np.ndarray | bool:
        return (t >= self.start) & (t <= self.stop)


def _samples(seconds: float, dt: float) -> int:
    return max(1, int(round(seconds / dt)))


def imu_quiet(imu: ImuSeries, config: StillConfig) -> np.ndarray:
    """Per IMU sample: True where rotation rate and acceleration variation stay under the thresholds."""
    if len(imu.stamps) < 3:
        return np.zeros(len(imu.stamps), dtype=bool)
    dt = float(np.median(np.diff(imu.stamps)))
    smooth = _samples(config.smooth_s, dt)
    window = _samples(config.window_s, dt)
    gyro = uniform_filter1d(imu.angular_velocity, smooth, axis=0, mode="nearest")
    accel = uniform_filter1d(imu.linear_acceleration, smooth, axis=0, mode="nearest")
    gyro_peak = maximum_filter1d(np.linalg.norm(gyro, axis=1), window, mode="nearest")
    deviation = np.abs(accel - uniform_filter1d(accel, window, axis=0, mode="nearest")).max(axis=1)
    accel_peak = maximum_filter1d(deviation, window, mode="nearest")
    return (gyro_peak < config.gyro_threshold) & (accel_peak < config.accel_threshold)


def detect_still(
    imu: ImuSeries,
    odometry_stamps: np.ndarray,
    linear_speed: np.ndarray,
    angular_speed: np.ndarray,
    config: StillConfig,
) -> list[StillPeriod]:
    """Periods (trimmed by the margin) at least `min_duration_s` long where the platform is still."""
    quiet = imu_quiet(imu, config)
    if len(odometry_stamps):
        lin = np.interp(imu.stamps, odometry_stamps, linear_speed)
        ang = np.interp(imu.stamps, odometry_stamps, angular_speed)
        inside = (imu.stamps >= odometry_stamps[0]) & (imu.stamps <= odometry_stamps[-1])
        quiet &= inside & (lin < config.velocity_threshold) & (ang < config.angular_velocity_threshold)
    return _runs(imu.stamps, quiet, config)


def _runs(stamps: np.ndarray, flags: np.ndarray, config: StillConfig) -> list[StillPeriod]:
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.diff(padded)
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    periods = []
    for a, b in zip(starts, stops, strict=True):
        start, stop = stamps[a] + config.margin_s, stamps[b] - config.margin_s
        if stop - start >= config.min_duration_s:
            periods.append(StillPeriod(float(start), float(stop)))
    return periods
