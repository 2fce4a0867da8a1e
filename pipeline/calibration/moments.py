"""Still moments of a bag and the clouds each lidar recorded at them, in its own frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.bags.frames import PointFrame
from lidarbench.pipeline.bags.imu import read_imu
from lidarbench.pipeline.bags.reader import TiersBag
from lidarbench.pipeline.calibration.config import LIVOX, CalibrationConfig


@dataclass(frozen=True)
class Moment:
    stamp: float
    clouds: dict[str, np.ndarray]  # sensor name -> (N, 3) float64 in the sensor frame


def still_times(bag: TiersBag, config: CalibrationConfig) -> tuple[list[float], list[str]]:
    """Up to `config.moments` record times at which the platform stood still, spread apart."""
    warnings: list[str] = []
    candidates = bag.stamps(config.imu_sensor if bag.has(config.imu_sensor, "points") else "OS0-128")
    if not bag.has(config.imu_sensor, "imu"):
        warnings.append(f"no {config.imu_sensor} IMU in the bag: moments chosen evenly, stillness not checked")
        picks = np.linspace(0, len(candidates) - 1, config.moments).round().astype(int)
        return [float(candidates[i]) for i in np.unique(picks)], warnings
    t, gyro, accel = _imu(bag, config.imu_sensor)
    still = [c for c in candidates if _is_still(c, t, gyro, accel, config)]
    chosen: list[float] = []
    for c in _spread(still, config.moments):
        if all(abs(c - x) >= config.min_moment_gap_s for x in chosen):
            chosen.append(c)
    if not chosen:
        warnings.append("the IMU shows no still moment: calibrating on moving frames (motion distortion)")
        chosen = [float(candidates[len(candidates) // 2])]
    elif len(chosen) < config.moments:
        warnings.append(f"only {len(chosen)} still moment(s) found of the {config.moments} asked for")
    return chosen, warnings


def _imu(bag: TiersBag, sensor: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    series = read_imu(bag, sensor)
    return series.stamps, series.angular_velocity, series.linear_acceleration


def _is_still(t0: float, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray, config: CalibrationConfig) -> bool:
    half = config.still_window_s / 2
    window = (t >= t0 - half) & (t <= t0 + half + config.livox_frames * 0.1)
    if window.sum() < 5:
        return False
    gyro_max = np.linalg.norm(gyro[window], axis=1).max()
    accel_std = np.linalg.norm(accel[window], axis=1).std()
    return bool(gyro_max < config.still_gyro_rad_s and accel_std < config.still_accel_std)


def _spread(times: list[float], n: int) -> list[float]:
    if len(times) <= n:
        return list(times)
    picks = np.linspace(0, len(times) - 1, n * 4).round().astype(int)
    return [times[i] for i in dict.fromkeys(picks.tolist())]


def gather(bag: TiersBag, stamp: float, sensors: list[str], config: CalibrationConfig) -> Moment:
    """The OS0 frame nearest `stamp` and each sensor's cloud from there on (Livox: several frames)."""
    clouds = {}
    for sensor in sensors:
        count = config.livox_frames if sensor in LIVOX else 1
        first = bag.index_at(sensor, stamp)
        frames = [bag.frame(sensor, i) for i in range(first, min(first + count, bag.count(sensor)))]
        clouds[sensor] = _clip(np.concatenate([_xyz(f) for f in frames]), config)
    return Moment(stamp, clouds)


def _xyz(frame: object) -> np.ndarray:
    if not isinstance(frame, PointFrame):
        raise TypeError(f"expected a point cloud, got {type(frame).__name__}")
    return frame.xyz().astype(np.float64)


def _clip(points: np.ndarray, config: CalibrationConfig) -> np.ndarray:
    r = np.linalg.norm(points, axis=1)
    return points[np.isfinite(r) & (r > config.min_range_m) & (r < config.max_range_m)]
