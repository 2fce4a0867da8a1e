"""Multi-lidar extrinsic calibration against the OS0 by joint GICP over still moments, with overlays.

Names are imported lazily so that reading an extrinsics file (e.g. `lidarbench ape --extrinsic-kind
calibration.json`) does not load the registration libraries."""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CalibrationConfig": "lidarbench.pipeline.calibration.config",
    "CalibrationResult": "lidarbench.pipeline.calibration.result",
    "SensorCalibration": "lidarbench.pipeline.calibration.result",
    "ExtrinsicSet": "lidarbench.pipeline.calibration.extrinsics",
    "ExtrinsicsError": "lidarbench.pipeline.calibration.extrinsics",
    "load_extrinsics": "lidarbench.pipeline.calibration.extrinsics",
    "manifest_set": "lidarbench.pipeline.calibration.extrinsics",
    "read_extrinsics": "lidarbench.pipeline.calibration.extrinsics",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'lidarbench.pipeline.calibration' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
