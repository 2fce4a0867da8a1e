"""What a run needs to know about the rig besides the scans: the lidar's extrinsic, which IMU goes with it (where
it sits and how noisy it is), and the reference trajectory of the bag when it has one.

A digital twin writes its truth beside the bag (the *.extrinsics.json it simulated with, the *.sim.json with the
IMU noise it drew, the *.base_link.tum trajectory); its IMUs sit exactly in their lidar's frame. A real TIERS bag
uses the manifest's published extrinsics, the IMU offsets of the sensors' manuals and the datasheet noise."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.baselines.base import ImuSetup
from lidarbench.pipeline.errors import BaselineError
from lidarbench.pipeline.geometry import invert
from lidarbench.pipeline.manifest import Manifest

# Real sensors: pose of the IMU in its lidar's frame (sensor_T_imu, translation in m, no rotation). Ouster:
# the imu_to_sensor_transform the OS0/OS1 firmware reports (6.253, -11.775, 7.645 mm); Livox: the IMU offset of
# the Avia and Horizon manuals (the lidar sits at +41.65, +23.26, -28.4 mm and +55.12, +22.26, -29.7 mm in the IMU
# frame).
SENSOR_T_IMU_REAL = {
    "OS0": (0.006253, -0.011775, 0.007645),
    "OS1": (0.006253, -0.011775, 0.007645),
    "Avia": (-0.04165, -0.02326, 0.0284),
    "Hori": (-0.05512, -0.02226, 0.0297),
}
# Datasheet noise densities (gyro deg/s/sqrt(Hz), accel ug/sqrt(Hz)) of the IMUs in the manifest's Table I.
DATASHEET_NOISE = {"ICM-20948": (0.015, 230.0), "BOSCH BMI088": (0.014, 175.0)}
# Bias random walks are not in the datasheets; these are the usual MEMS figures of calibration tools' examples.
GYRO_BIAS_WALK = 1e-5  # rad/s^2/sqrt(Hz)
ACCEL_BIAS_WALK = 1e-4  # m/s^3/sqrt(Hz)
# The VLP-16 has no IMU: an IMU pipeline on it takes the OS0's (the rig's reference lidar) through the extrinsics.
FALLBACK_IMU = "OS0"


@dataclass(frozen=True)
class Twin:
    """A digital twin's truth files beside its bag (None where missing)."""

    extrinsics: Path | None
    sim: Path | None
    truth: Path | None


def twin_files(bag: Path) -> Twin:
    stem = bag.name[: -len(".bag")] if bag.name.endswith(".bag") else bag.name
    found = [bag.parent / f"{stem}{suffix}" for suffix in (".extrinsics.json", ".sim.json", ".base_link.tum")]
    extrinsics, sim, truth = (p if p.exists() else None for p in found)
    return Twin(extrinsics, sim, truth)


def extrinsics(bag: Path, manifest: Manifest, source: str | Path | None = None) -> tuple[dict[str, np.ndarray], str]:
    """sensor name -> 4x4 sensor -> base_link, and where they come from: `source` (published, nominal, a
    calibration.json) when given, else the twin's own beside the bag, else the manifest's published set."""
    from lidarbench.pipeline.calibration import load_extrinsics

    twin = twin_files(bag)
    chosen = source if source is not None else (twin.extrinsics or "published")
    try:
        return load_extrinsics(chosen, manifest), str(chosen)
    except ValueError as exc:
        raise BaselineError(str(exc)) from None


def extrinsic(table: dict[str, np.ndarray], manifest: Manifest, sensor: str) -> np.ndarray:
    name = manifest.sensor(sensor).name
    if name not in table:
        raise BaselineError(f"no extrinsic for {sensor} (the extrinsics have {', '.join(sorted(table))})")
    return table[name]


def imu_sensor(manifest: Manifest, lidar: str, wanted: str | None, has_imu: Any) -> str:
    """Whose IMU goes with the lidar: `wanted`, else the lidar's own, else the OS0's (VLP-16)."""
    if wanted:
        key = manifest.sensor(wanted).key
        if not has_imu(key):
            raise BaselineError(f"the bag has no IMU stream of {key}")
        return key
    own = manifest.sensor(lidar)
    if own.imu and has_imu(own.key):
        return own.key
    if has_imu(FALLBACK_IMU):
        return FALLBACK_IMU
    raise BaselineError(f"the bag has no IMU for {own.key} ({own.name} has {'none' if not own.imu else 'no stream'}"
                        f" and there is no {FALLBACK_IMU} IMU stream); pick a lidar-only pipeline")


def imu_setup(bag: Path, manifest: Manifest, lidar: str, imu: str, table: dict[str, np.ndarray],
              rate_hz: float) -> ImuSetup:
    """imu_T_lidar through base_link (p_imu = inv(E_imu_host) E_lidar sensor_T_imu...), noise as densities."""
    twin = twin_files(bag)
    host_t_imu = np.eye(4)
    if twin.sim is None:
        host_t_imu[:3, 3] = SENSOR_T_IMU_REAL.get(imu, (0.0, 0.0, 0.0))
    base_t_imu = extrinsic(table, manifest, imu) @ host_t_imu
    imu_t_lidar = invert(base_t_imu) @ extrinsic(table, manifest, lidar)
    if twin.sim is not None:
        noise = json.loads(twin.sim.read_text(encoding="utf-8"))["config"]["noise"]
        # The twin draws white noise per sample with these sigmas: density = sigma / sqrt(rate). Its biases are
        # constant, so the walk is only a small floor that keeps the filters from freezing the bias.
        return ImuSetup(imu, imu_t_lidar, rate_hz, float(noise["gyro_sigma"]) / math.sqrt(rate_hz),
                        float(noise["accel_sigma"]) / math.sqrt(rate_hz), GYRO_BIAS_WALK, ACCEL_BIAS_WALK,
                        float(noise["gyro_bias_sigma"]), f"digital twin noise ({twin.sim.name})")
    model = manifest.sensor(imu).imu or ""
    gyro_deg, accel_ug = DATASHEET_NOISE.get(model, DATASHEET_NOISE["ICM-20948"])
    return ImuSetup(imu, imu_t_lidar, rate_hz, math.radians(gyro_deg), accel_ug * 1e-6 * 9.80665,
                    GYRO_BIAS_WALK, ACCEL_BIAS_WALK, 1e-3, f"{model or 'ICM-20948'} datasheet noise")


def reference(bag: Path, ground_truth: str | Path | None = None) -> tuple[Any, str] | None:
    """(Trajectory of base_link, its source) to score a run with: `ground_truth` (a file) when given, else the
    twin's truth beside the bag, else the bag's MOCAP poses, else its GNSS fixes (positions only); None when the
    bag has none of them."""
    from lidarbench.pipeline.trajectory.read import parse_trajectory

    path = Path(ground_truth) if ground_truth else twin_files(bag).truth
    if path is not None:
        return parse_trajectory(path.read_bytes(), path.name, None).trajectory, str(path)
    return _bag_reference(bag)


def _bag_reference(bag: Path) -> tuple[Any, str] | None:
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.trajectory.core import Trajectory

    with open_bag(bag) as b:
        for sensor, role in (("MOCAP", "pose"), ("GNSS", "fix")):
            if not b.has(sensor, role):
                continue
            frames = list(b.frames([sensor], roles=(role,)))
            if len(frames) < 2:
                continue
            stamps = np.array([f.stamp for f in frames])
            if role == "pose":
                pos = np.array([f.position for f in frames])
                quat = np.array([f.quaternion_xyzw for f in frames])
                return Trajectory(stamps, pos, quat), f"{bag.name} {sensor}"
            pos = np.array([f.enu for f in frames])
            quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(frames), 1))
            return Trajectory(stamps, pos, quat, has_orientation=False), f"{bag.name} {sensor} (positions only)"
    return None
