"""The one small interface every SLAM/odometry pipeline sits behind, whatever implements it (evalio's compiled
pipelines, the kiss-icp Python package, a user's own).

A pipeline is an object with `info() -> PipelineInfo` and `start(params, lidar, imu) -> Odometry`. The runner
(lidarbench.pipeline.baselines.run) feeds the Odometry the bag's IMU samples and lidar scans in time order, each
scan as a row-major grid (LidarSetup.rows x LidarSetup.columns, GRID_DTYPE, zeros where the sensor had no return),
and collects the poses it returns: T_world_lidar as 4x4 matrices, the world frame being the pipeline's own."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from lidarbench.pipeline.errors import BaselineError

ParamValue = bool | int | float | str
LidarKind = Literal["ouster", "velodyne", "livox"]
# The TIERS lidars a pipeline is judged against (manifest keys), in Table I order.
TIERS_LIDARS: tuple[str, ...] = ("Velo", "OS1", "OS0", "Hori", "Avia")
# One scan as the runner hands it over: the bag reader's normalised point layout (time in s from the scan stamp,
# ring = grid row), so a grid is a plain copy of the decoded frame.
GRID_DTYPE = np.dtype(
    {"names": ["x", "y", "z", "intensity", "time", "ring"],
     "formats": ["<f4", "<f4", "<f4", "<f4", "<f4", "<u2"],
     "offsets": [0, 4, 8, 12, 16, 20], "itemsize": 24}
)


@dataclass(frozen=True)
class LidarSetup:
    """What a pipeline is told about the lidar before the first scan."""

    sensor: str  # manifest key, e.g. OS0
    model: str  # manifest name, e.g. OS0-128
    kind: LidarKind
    rows: int  # beams (spinning) or emitter lines (Livox)
    columns: int  # points per row and scan
    rate_hz: float
    min_range_m: float
    max_range_m: float
    has_time: bool  # per-point time offsets are real (not all zero)


@dataclass(frozen=True)
class ImuSetup:
    """The IMU that goes with the lidar: where it sits and how noisy it is (continuous-time densities)."""

    sensor: str  # whose IMU (manifest key)
    imu_T_lidar: np.ndarray  # 4x4: p_imu = imu_T_lidar @ p_lidar
    rate_hz: float
    gyro_noise: float  # rad/s/sqrt(Hz)
    accel_noise: float  # m/s^2/sqrt(Hz)
    gyro_bias_walk: float  # rad/s^2/sqrt(Hz)
    accel_bias_walk: float  # m/s^3/sqrt(Hz)
    bias_init: float  # initial bias standard deviation
    source: str  # where the figures come from (twin config, datasheet)


@dataclass(frozen=True)
class PipelineInfo:
    """What `lidarbench pipelines` lists. `lidars` maps each TIERS lidar key to None when the pipeline accepts it,
    else the reason it cannot take it."""

    name: str
    version: str
    url: str
    description: str
    default_params: dict[str, ParamValue]
    needs_imu: bool
    source: str  # the package that implements it, with its version
    lidars: dict[str, str | None] = field(default_factory=dict)
    needs_point_time: bool = False

    def refusal(self, sensor: str) -> str | None:
        """None when the pipeline takes this lidar, else why not."""
        return self.lidars.get(sensor, f"{self.name} does not list {sensor} among the lidars it takes")

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "version": self.version, "url": self.url, "description": self.description,
            "source": self.source, "needs_imu": self.needs_imu, "needs_point_time": self.needs_point_time,
            "default_params": dict(self.default_params),
            "lidars": {k: v is None for k, v in self.lidars.items()},
            "refused": {k: v for k, v in self.lidars.items() if v is not None},
        }


class Odometry(Protocol):
    """One running pipeline instance (one run)."""

    def add_imu(self, stamp: float, gyro: np.ndarray, accel: np.ndarray) -> None: ...

    def add_lidar(self, stamp: float, grid: np.ndarray) -> list[tuple[float, np.ndarray]]:
        """One scan (stamp = start of the scan, s); returns the poses estimated since the last call as
        (stamp, T_world_lidar 4x4)."""
        ...

    def finish(self) -> list[tuple[float, np.ndarray]]:
        """Poses still held back after the last scan."""
        ...


class BaselinePipeline(Protocol):
    def info(self) -> PipelineInfo: ...

    def start(self, params: dict[str, ParamValue], lidar: LidarSetup, imu: ImuSetup | None) -> Odometry: ...


def merge_params(info: PipelineInfo, overrides: Mapping[str, Any]) -> dict[str, ParamValue]:
    """default_params() with the overrides on top, each checked against the default's type. Compiled pipelines
    need the full set (an empty dict crashes CT-ICP and LIO-SAM), so the merge always starts from the defaults."""
    defaults = info.default_params
    merged = dict(defaults)
    for key, value in overrides.items():
        if key not in defaults:
            raise BaselineError(f"{info.name} has no parameter {key!r}; it accepts: {_accepted(defaults)}")
        merged[key] = coerce_param(info.name, key, value, defaults[key], defaults)
    return merged


def coerce_param(pipeline: str, key: str, value: Any, default: ParamValue,
                 defaults: Mapping[str, ParamValue]) -> ParamValue:
    """`value` (a JSON value, or the text of --set KEY=VALUE) as the type of the default, or a BaselineError that
    names the key, the expected type and the accepted keys."""
    want = type(default)
    text = value.strip() if isinstance(value, str) else None
    try:
        if want is bool:
            if isinstance(value, bool):
                return value
            if text is not None and text.lower() in ("true", "false", "1", "0", "yes", "no", "on", "off"):
                return text.lower() in ("true", "1", "yes", "on")
            raise ValueError
        if want is int:
            if isinstance(value, bool) or isinstance(value, float):
                raise ValueError
            return int(value)
        if want is float:
            if isinstance(value, bool):
                raise ValueError
            out = float(value)
            if not np.isfinite(out):
                raise ValueError
            return out
        if isinstance(value, bool | int | float):
            raise ValueError
        return str(value)
    except (TypeError, ValueError):
        raise BaselineError(
            f"{pipeline} parameter {key!r} takes a {want.__name__} (default {default!r}), not {value!r}; "
            f"accepted parameters: {_accepted(defaults)}") from None


def _accepted(defaults: Mapping[str, ParamValue]) -> str:
    return ", ".join(f"{k} ({type(v).__name__})" for k, v in sorted(defaults.items()))
