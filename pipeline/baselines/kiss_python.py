"""The `kiss-icp` Python package (PRBonn, MIT; already a dependency of the mapping pipeline) as one more
baseline: the same frame-by-frame KISS-ICP the prior-map pipeline uses (lidarbench.pipeline.mapping.odometry),
with our constant-velocity deskew from the per-point times. It takes every lidar (no scanlines needed)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

import numpy as np
from lidarbench.pipeline.baselines.base import TIERS_LIDARS, ImuSetup, LidarSetup, ParamValue, PipelineInfo

NAME = "kiss-icp-py"
# OdometryConfig's defaults, made explicit because a parameter must have a type: voxel_size 0 means KISS-ICP's
# rule (max_range / 100) and fixed_threshold 0 its adaptive threshold. Deskew is off: on the 8 s corridor twin
# (OS0 512x10) the mapping odometry's deskew raised the APE from 3.3 cm to 35 cm (1.2 m with the adaptive
# threshold), while evalio's own deskew changes KISS-ICP by about a centimetre.
DEFAULTS: dict[str, ParamValue] = {
    "min_range": 0.5, "max_range": 100.0, "voxel_size": 0.0, "deskew": False, "max_points_per_voxel": 20,
    "fixed_threshold": 0.3, "initial_threshold": 1.0, "num_threads": 2,
}


class KissIcpPython:
    def __init__(self, name: str = NAME) -> None:
        self._name = name

    def info(self) -> PipelineInfo:
        try:
            v = version("kiss-icp")
        except PackageNotFoundError:
            v = "not installed"
        return PipelineInfo(
            name=self._name, version=v, url="https://github.com/PRBonn/kiss-icp",
            description="KISS-ICP from the kiss-icp Python package, frame by frame, with lidarbench's "
            "constant-velocity deskew (the odometry of the prior-map pipeline).",
            default_params=dict(DEFAULTS), needs_imu=False, source=f"kiss-icp {v} (Python package)",
            lidars=dict.fromkeys(TIERS_LIDARS))

    def start(self, params: dict[str, ParamValue], lidar: LidarSetup, imu: ImuSetup | None) -> KissOdometry:
        return KissOdometry(params, lidar)


class KissOdometry:
    def __init__(self, params: dict[str, ParamValue], lidar: LidarSetup) -> None:
        from lidarbench.pipeline.mapping.config import OdometryConfig
        from lidarbench.pipeline.mapping.odometry import SpinningOdometry

        config = OdometryConfig(
            min_range=float(params["min_range"]), max_range=float(params["max_range"]),
            voxel_size=float(params["voxel_size"]) or None, deskew=bool(params["deskew"]),
            max_points_per_voxel=int(params["max_points_per_voxel"]),
            fixed_threshold=float(params["fixed_threshold"]) or None,
            initial_threshold=float(params["initial_threshold"]), num_threads=int(params["num_threads"]))
        self._odometry = SpinningOdometry(config)
        self._min, self._max = config.min_range, config.max_range

    def add_imu(self, stamp: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        return None

    def add_lidar(self, stamp: float, grid: np.ndarray) -> list[tuple[float, np.ndarray]]:
        xyz = np.stack([grid["x"], grid["y"], grid["z"]], axis=1).astype(np.float64)
        r = np.linalg.norm(xyz, axis=1)
        keep = np.isfinite(r) & (r >= self._min) & (r <= self._max)
        if keep.sum() < 100:
            return []
        pose, _ = self._odometry.step(stamp, xyz[keep], grid["time"][keep].astype(np.float64))
        return [(stamp, pose)]

    def finish(self) -> list[tuple[float, np.ndarray]]:
        return []
