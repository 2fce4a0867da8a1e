"""Settings of multi-lidar calibration against the OS0."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lidarbench.pipeline.calibration.gicp import DEFAULT_STAGES, GicpStage

REFERENCE = "OS0-128"
LIVOX = ("Avia", "Horizon")


@dataclass(frozen=True)
class CalibrationConfig:
    """`initial` is "published", "nominal" or the path of an extrinsics JSON (calibration.json or a
    twin's *.extrinsics.json). A still moment is a time at which the IMU saw neither rotation nor
    acceleration change for `still_window_s`; the Livox clouds of a moment integrate `livox_frames`
    frames (the dataset's own tool uses five) because one frame of a non-repetitive pattern is sparse."""

    sensors: tuple[str, ...] = ("OS1-64", "VLP-16", "Avia", "Horizon")
    initial: str | Path = "published"
    moments: int = 3
    min_moment_gap_s: float = 1.0
    livox_frames: int = 5
    still_window_s: float = 0.6
    still_gyro_rad_s: float = 0.03
    still_accel_std: float = 0.05  # m/s^2 (pipeline.bags.imu converts a Livox IMU's g)
    imu_sensor: str = "OS0-128"
    max_range_m: float = 40.0
    min_range_m: float = 0.5
    stages: tuple[GicpStage, ...] = field(default=DEFAULT_STAGES)
    threads: int = 2
