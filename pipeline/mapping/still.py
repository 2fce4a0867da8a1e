"""Still periods of the platform: a quiet IMU (Algorithm 1's condition), vetoed where the odometry glides.

The IMU decides, with thresholds no lower than its own noise floor allows (estimated from the recording, so a
noisier IMU or a vibrating cart does not lose every still period); the odometry only vetoes what an IMU cannot
see, a constant-velocity glide, and only when its positions over the window really lie on a line (scan-matching
jitter or an odometry oscillating about a standing platform is not a glide, since the IMU saw no acceleration)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.bags.frames import ImuSeries
from lidarbench.pipeline.mapping.config import StillConfig
from lidarbench.pipeline.mapping.odometry import Odometry
from scipy.ndimage import maximum_filter1d, median_filter, uniform_filter1d


@dataclass(frozen=True)
class StillPeriod:
    start: float
    stop: float

    @property
    def duration(self) -> float:
        return self.stop - self.start

    def contains(self, t: np.ndarray | float) -> np.ndarray | bool:
        return (t >= self.start) & (t <= self.stop)


@dataclass(frozen=True)
class ImuThresholds:
    """The thresholds applied to one IMU series: the configured ones, raised to `noise_factor` times the
    smoothed white noise estimated from the data where that is higher; and the gyro bias taken off |w|."""

    gyro_noise: float  # rad/s per sample, white noise estimated from the quietest windows
    accel_noise: float  # m/s^2 per sample
    gyro_rate: float  # rad/s, max |w - bias| (smoothed)
    gyro_deviation: float  # rad/s, max deviation of the smoothed rate from its window mean
    accel_deviation: float  # m/s^2, max deviation of the smoothed acceleration from its window mean
    gyro_bias: tuple[float, float, float]


def _samples(seconds: float, dt: float) -> int:
    return max(1, int(round(seconds / dt)))


def white_noise(values: np.ndarray, window: int, quantile: float) -> float:
    """Per-sample white-noise sigma of a (N, 3) signal: first differences (which cancel the slow motion) over
    the quietest windows, the largest axis. Motion only adds to the differences, so a low quantile of the
    windowed RMS is the sensor's floor as long as the recording has some quiet stretch."""
    diffs = np.diff(values, axis=0)
    if len(diffs) < window:
        return 0.0
    rms = np.sqrt(uniform_filter1d(diffs**2, window, axis=0, mode="nearest"))
    return float(np.quantile(rms, quantile, axis=0).max() / np.sqrt(2.0))


def _deviation(smoothed: np.ndarray, window: int) -> np.ndarray:
    """Per sample the largest deviation over the window of the smoothed signal from its window mean."""
    deviation = np.abs(smoothed - uniform_filter1d(smoothed, window, axis=0, mode="nearest")).max(axis=1)
    return maximum_filter1d(deviation, window, mode="nearest")


def _quiet_parts(imu: ImuSeries, config: StillConfig) -> tuple[np.ndarray, np.ndarray, ImuThresholds]:
    dt = float(np.median(np.diff(imu.stamps)))
    smooth, window = _samples(config.smooth_s, dt), _samples(config.window_s, dt)
    noise_window = _samples(config.noise_window_s, dt)
    gyro_noise = white_noise(imu.angular_velocity, noise_window, config.noise_quantile)
    accel_noise = white_noise(imu.linear_acceleration, noise_window, config.noise_quantile)
    # the smoothed signal's noise is sigma / sqrt(samples averaged); noise_factor sigmas bound its window maxima
    floor = config.noise_factor / np.sqrt(smooth)
    gyro = uniform_filter1d(imu.angular_velocity, smooth, axis=0, mode="nearest")
    accel = uniform_filter1d(imu.linear_acceleration, smooth, axis=0, mode="nearest")
    gyro_dev_limit = max(config.gyro_deviation_threshold, floor * gyro_noise)
    accel_dev_limit = max(config.accel_threshold, floor * accel_noise)
    steady = (_deviation(gyro, window) < gyro_dev_limit) & (_deviation(accel, window) < accel_dev_limit)
    # the gyro bias (constant plus a slow random walk) is the median rate where the IMU is steady; without such
    # samples (a recording that never stands) none is taken off
    bias = np.median(gyro[steady], axis=0) if steady.sum() * dt >= config.min_duration_s else np.zeros(3)
    bias = np.clip(bias, -config.max_gyro_bias, config.max_gyro_bias)
    gyro_limit = max(config.gyro_threshold, floor * gyro_noise)
    rate = maximum_filter1d(np.linalg.norm(gyro - bias, axis=1), window, mode="nearest")
    thresholds = ImuThresholds(gyro_noise, accel_noise, gyro_limit, gyro_dev_limit, accel_dev_limit,
                               (float(bias[0]), float(bias[1]), float(bias[2])))
    return steady, rate, thresholds


def imu_thresholds(imu: ImuSeries, config: StillConfig) -> ImuThresholds | None:
    """The thresholds `imu_quiet` applies to this series (None for fewer than 3 samples)."""
    return None if len(imu.stamps) < 3 else _quiet_parts(imu, config)[2]


def imu_quiet(imu: ImuSeries, config: StillConfig) -> np.ndarray:
    """Per IMU sample: True where the rotation rate (bias removed) and the variation of rate and acceleration
    over the window stay under the thresholds (see `ImuThresholds`)."""
    if len(imu.stamps) < 3:
        return np.zeros(len(imu.stamps), dtype=bool)
    steady, rate, thresholds = _quiet_parts(imu, config)
    return steady & (rate < thresholds.gyro_rate)


def odometry_glides(odometry: Odometry, config: StillConfig) -> np.ndarray:
    """Per odometry frame: True where its positions (median-filtered) over `velocity_span_s` around the frame fit
    a line of speed above `velocity_threshold` whose displacement exceeds `glide_fit_ratio` times the fit's RMS
    residual. A glide is a line in time; jitter and oscillations are not, and the IMU already vetoes the rest."""
    n = len(odometry.stamps)
    if n < 2:
        return np.zeros(n, dtype=bool)
    t = odometry.stamps - odometry.stamps[0]
    x = median_filter(odometry.poses[:, :3, 3], size=(min(config.velocity_median_frames, n), 1), mode="nearest")
    x = x - x[0]
    a = np.clip(np.searchsorted(t, t - config.velocity_span_s / 2), 0, n - 1)
    b = np.clip(np.searchsorted(t, t + config.velocity_span_s / 2, side="right") - 1, 0, n - 1)
    b = np.where(b == a, np.minimum(a + 1, n - 1), b)
    a = np.where(b == a, np.maximum(b - 1, 0), a)

    def window_sum(v: np.ndarray) -> np.ndarray:  # sum over frames a..b of each window
        c = np.concatenate([np.zeros((1, *v.shape[1:])), np.cumsum(v, axis=0)])
        return c[b + 1] - c[a]

    count = (b - a + 1).astype(np.float64)
    st, stt = window_sum(t), window_sum(t * t)
    sx, stx, sxx = window_sum(x), window_sum(t[:, None] * x), window_sum(x * x)
    var_t = np.maximum(stt - st * st / count, 1e-12)
    cov = stx - st[:, None] * sx / count[:, None]
    slope = cov / var_t[:, None]
    residual = np.maximum((sxx - sx * sx / count[:, None]) - slope * cov, 0.0).sum(axis=1)
    rms = np.sqrt(residual / count)
    speed = np.linalg.norm(slope, axis=1)
    displacement = speed * (t[b] - t[a])
    return (speed > config.velocity_threshold) & (displacement > config.glide_fit_ratio * rms)


def detect_still(imu: ImuSeries, odometry: Odometry | None, config: StillConfig) -> list[StillPeriod]:
    """Periods at least `min_duration_s` long where the IMU is quiet and the odometry does not glide.

    The odometry's rotation is not used: the gyro measures rotation far better than scan matching, whose yaw of a
    still platform in a corridor wanders by up to 0.15 rad/s."""
    quiet = imu_quiet(imu, config)
    if odometry is not None and len(odometry.stamps):
        # any glide frame next to a sample vetoes it: interpolating the flag must not dilute it
        glides = np.interp(imu.stamps, odometry.stamps, odometry_glides(odometry, config).astype(np.float64)) > 0
        inside = (imu.stamps >= odometry.stamps[0]) & (imu.stamps <= odometry.stamps[-1])
        quiet &= inside & ~glides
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
