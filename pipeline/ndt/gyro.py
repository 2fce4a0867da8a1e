"""A lidar's rotation within its sweep from a gyro, for deskewing.

A constant-velocity deskew takes the sweep's rotation from the poses of the scans before it. A pushed cart
sways in roll and pitch at 1-3 Hz (the twin's wobble, a real cart's casters and floor), so its angular rate
changes within a 0.1 s sweep and between scans; the lagged, noisy rate then tilts the deskewed scan, and NDT
answers with a tilted, vertically shifted pose that feeds the next scan's rate (hall/301 realistic twin, 15 s:
14.3 mm / 0.169 deg with that deskew, 0.63 mm / 0.039 deg with the exact motion). A gyro at 200 Hz measures the
rate itself; integrated over the sweep it gives each column's rotation."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.ndt import _kernels


@dataclass(frozen=True)
class GyroRotations:
    """Cumulative integral of the bias-corrected angular rate, in the lidar's frame, at the IMU's stamps."""

    stamps: np.ndarray  # (N,) s, increasing
    integral: np.ndarray  # (N, 3) rad, trapezoidal integral of the rate from the first sample
    bias: np.ndarray  # (3,) rad/s removed, in the IMU's frame

    @classmethod
    def from_imu(cls, stamps: np.ndarray, angular_velocity: np.ndarray, imu_to_lidar: np.ndarray,
                 still: Sequence[tuple[float, float]] = ()) -> GyroRotations:  # fmt: skip
        """`imu_to_lidar`: the rotation (3x3) from the IMU's frame to the lidar's; `still`: (start, stop) stamps
        when the platform stood, whose mean rate is the gyro's bias (none: no bias removed)."""
        stamps = np.asarray(stamps, dtype=np.float64)
        rate = np.asarray(angular_velocity, dtype=np.float64)
        inside = np.zeros(len(stamps), dtype=bool)
        for a, b in still:
            inside |= (stamps >= a) & (stamps <= b)
        bias = rate[inside].mean(axis=0) if inside.any() else np.zeros(3)
        lidar_rate = (rate - bias) @ np.asarray(imu_to_lidar, dtype=np.float64)[:3, :3].T
        steps = 0.5 * (lidar_rate[1:] + lidar_rate[:-1]) * np.diff(stamps)[:, None]
        integral = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
        return cls(stamps, integral, bias)

    def covers(self, start: float, stop: float) -> bool:
        return len(self.stamps) > 1 and self.stamps[0] <= start and stop <= self.stamps[-1]

    def _at(self, t: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(t, self.stamps, self.integral[:, k]) for k in range(3)], axis=1)

    def rotvecs(self, stamp: float, times: np.ndarray) -> np.ndarray:
        """(N, 3) rotation vectors of the lidar at `stamp + times` relative to `stamp` (first order: the
        rotation within a sweep is under a few degrees, where the neglected commutator is below 1e-4 rad)."""
        times = np.asarray(times, dtype=np.float64).ravel()
        unique, inverse = np.unique(times, return_inverse=True)  # an Ouster has one time per column
        rel = self._at(stamp + unique) - self._at(np.array([stamp]))
        return np.ascontiguousarray(rel[inverse])

    def rotate(self, xyz: np.ndarray, stamp: float, times: np.ndarray) -> np.ndarray:
        """Points (N, >=3) measured at `stamp + times` rotated into the lidar's frame at `stamp` by the rotations
        of `rotvecs` (compiled, one rotation per distinct time: ~1 ms for a 131k-point OS0 frame against ~20 ms
        for rotvecs' sort of the times and a per-point Rodrigues)."""
        pts = np.asarray(xyz)[:, :3]
        times = np.ascontiguousarray(times, dtype=np.float64).ravel()
        return _kernels.gyro_rotate(pts, times, float(stamp), self.stamps, np.ascontiguousarray(self.integral))
