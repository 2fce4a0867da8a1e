"""Multi-lidar extrinsic calibration against the OS0 by joint GICP over still moments, with overlays."""

from pipeline.calibration.config import CalibrationConfig
from pipeline.calibration.extrinsics import load_extrinsics, manifest_extrinsics
from pipeline.calibration.result import CalibrationResult, SensorCalibration, read_calibration

__all__ = [
    "CalibrationConfig",
    "CalibrationResult",
    "SensorCalibration",
    "load_extrinsics",
    "manifest_extrinsics",
    "read_calibration",
]
