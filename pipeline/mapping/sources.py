"""What the mapping pipeline reads from a bag besides the clouds: extrinsics and the IMU series."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.errors import CalibrationError, MappingError
from lidarbench.pipeline.geometry import pose_matrix
from lidarbench.pipeline.manifest import Manifest
from lidarbench.pipeline.mapping.still import ImuSeries

STANDARD_GRAVITY = 9.80665


def twin_extrinsics_path(bag_path: Path) -> Path | None:
    """The digital twin's extrinsics JSON beside its bag (twin_<scene>_<seed>.extrinsics.json)."""
    stem = bag_path.name[: -len(".bag")] if bag_path.name.endswith(".bag") else bag_path.name
    candidate = bag_path.parent / f"{stem}.extrinsics.json"
    return candidate if candidate.exists() else None


def read_extrinsics_json(path: Path) -> dict[str, np.ndarray]:
    """Sensor (manifest key or name) -> 4x4 sensor->base_link, from {"sensors": {key: {...}}}."""
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{path}:{exc.lineno}: invalid JSON: {exc.msg}") from None
    out: dict[str, np.ndarray] = {}
    for key, item in data.get("sensors", {}).items():
        try:
            if "matrix" in item:
                m = np.asarray(item["matrix"], dtype=np.float64)
            else:
                m = pose_matrix(np.asarray(item["translation"]), np.asarray(item["quaternion_xyzw"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}: extrinsic of {key} has no matrix or translation + quaternion_xyzw "
                                   f"({exc})") from None
        if m.shape != (4, 4):
            raise CalibrationError(f"{path}: extrinsic of {key} is not a 4x4 matrix")
        out[key] = m
        if "sensor" in item:
            out[str(item["sensor"])] = m
    return out


def extrinsic_for(sensor: str, manifest: Manifest, overrides: dict[str, np.ndarray]) -> np.ndarray:
    """An override by key or name when there is one, else the manifest's published extrinsic."""
    s = manifest.sensor(sensor)
    for name in (s.key, s.name):
        if name in overrides:
            return overrides[name]
    return manifest.extrinsic(s.name).matrix()


def read_imu(bag: Any, sensor: str) -> ImuSeries:
    """The IMU stream of `sensor`, accelerations in m/s^2: the Livox driver publishes them in g, which
    shows as a still-platform magnitude near 1 instead of 9.8."""
    stamps, gyro, accel = [], [], []
    for frame in bag.frames(sensors=[sensor], roles=("imu",)):
        stamps.append(frame.stamp)
        gyro.append(frame.angular_velocity)
        accel.append(frame.linear_acceleration)
    if len(stamps) < 3:
        raise MappingError(f"{getattr(bag, 'path', 'bag')}: too few IMU samples of {sensor} ({len(stamps)})")
    acc = np.asarray(accel, dtype=np.float64)
    if 0.5 < float(np.median(np.linalg.norm(acc, axis=1))) < 2.0:
        acc = acc * STANDARD_GRAVITY
    order = np.argsort(stamps, kind="stable")
    return ImuSeries(np.asarray(stamps)[order], np.asarray(gyro, dtype=np.float64)[order], acc[order])
