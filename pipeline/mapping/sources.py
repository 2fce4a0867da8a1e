"""What the mapping pipeline reads from a bag besides the clouds: extrinsics and the IMU series (both through
their one reader: pipeline.calibration.extrinsics and pipeline.bags.imu)."""

from __future__ import annotations

from lidarbench.pipeline.bags.imu import read_imu
from lidarbench.pipeline.calibration.extrinsics import bag_extrinsics

__all__ = ["bag_extrinsics", "read_imu"]
