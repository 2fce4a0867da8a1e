"""evalio's compiled lidar and lidar-inertial odometry pipelines behind lidarbench's interface.

evalio (PyPI, MIT) is imported only when a pipeline is looked at, so the CLI stays light. What we learnt feeding
it from our bag reader (15-20 s corridor twin runs, OS0-128 1024x10):
* `set_params` must get the full default_params() with the overrides merged in: `{}` alone crashes CT-ICP and
  LIO-SAM (base.merge_params does that for every pipeline);
* estimates are poses of the IMU frame (T_world_imu; checked by moving imu_T_lidar by 1 m: the first pose moved
  by -1 m), so lidar poses are T_world_imu @ imu_T_lidar;
* LIO-SAM needs the gravity vector as +9.81 m/s^2 along z (what a still accelerometer reads, evalio's
  ImuParams.up()) and silently returns identity poses without a ring (row) per point; the runner rejects
  identity-only output;
* LOAM and FORM extract features along scanlines, so points must come row-major with their row and column
  (the runner's grid); the Livox rosette has no scanlines, so they refuse Livox lidars, as LIO-SAM does (its
  range-image projection assumes a spinning head);
* CT-ICP needs per-point time (every TIERS lidar driver publishes it; a bag without it is refused at the
  first scan)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from lidarbench.pipeline.baselines.base import (
    GRID_DTYPE,
    TIERS_LIDARS,
    ImuSetup,
    LidarSetup,
    ParamValue,
    PipelineInfo,
)
from lidarbench.pipeline.errors import BaselineError

SPINNING_ONLY = ("the Livox rosette has no scanlines, and this pipeline extracts its features along the "
                 "scanlines of a spinning lidar")
NO_SCANLINE_IMAGE = ("the Livox rosette has no scanlines, and LIO-SAM projects each scan into a spinning "
                     "lidar's ring x azimuth range image")


@dataclass(frozen=True)
class _Entry:
    """One evalio pipeline: our name, evalio's registry name, and what it needs."""

    name: str
    evalio_name: str
    needs_imu: bool
    refuse_livox: str | None = None
    needs_point_time: bool = False
    gravity_up: bool = True  # ImuParams gravity +9.81 z (LIO-SAM needs this sign; the others ignore it)


ENTRIES: tuple[_Entry, ...] = (
    _Entry("kiss-icp", "kiss", False),
    _Entry("genz-icp", "genz", False),
    _Entry("mad-icp", "mad", False),
    _Entry("ct-icp", "ct", False, needs_point_time=True),
    _Entry("loam", "loam", False, refuse_livox=SPINNING_ONLY),
    _Entry("form", "form", False, refuse_livox=SPINNING_ONLY),
    _Entry("lio-sam", "liosam", True, refuse_livox=NO_SCANLINE_IMAGE),
    _Entry("dlio", "dlio", True),
)
BY_NAME = {e.name: e for e in ENTRIES}
LIVOX = ("Hori", "Avia")


def _evalio_class(entry: _Entry) -> Any:
    try:
        from evalio import pipelines
    except ImportError as exc:  # the optional extra is not installed
        raise BaselineError(f"pipeline {entry.name} comes from evalio, which is not installed here ({exc}); "
                            "install it with: pip install 'lidarbench[baselines]'") from None
    found = pipelines.get_pipeline(entry.evalio_name)
    if isinstance(found, Exception):
        raise BaselineError(f"this evalio build has no pipeline {entry.evalio_name!r} ({found})")
    return found


def evalio_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("evalio")
    except PackageNotFoundError:
        return "not installed"


class EvalioPipeline:
    """A BaselinePipeline over one evalio pipeline class."""

    def __init__(self, name: str) -> None:
        self._entry = BY_NAME[name]

    def info(self) -> PipelineInfo:
        cls = _evalio_class(self._entry)
        doc = " ".join((cls.__doc__ or "").split())
        lidars = {k: (self._entry.refuse_livox if k in LIVOX else None) for k in TIERS_LIDARS}
        return PipelineInfo(
            name=self._entry.name, version=str(cls.version()), url=str(cls.url()), description=doc,
            default_params=dict(cls.default_params()), needs_imu=self._entry.needs_imu,
            source=f"evalio {evalio_version()} ({self._entry.evalio_name})", lidars=lidars,
            needs_point_time=self._entry.needs_point_time,
        )

    def start(self, params: dict[str, ParamValue], lidar: LidarSetup, imu: ImuSetup | None) -> EvalioOdometry:
        if self._entry.needs_point_time and not lidar.has_time:
            raise BaselineError(f"{self._entry.name} needs per-point time, and the {lidar.sensor} scans of this "
                                "bag carry none")
        return EvalioOdometry(_evalio_class(self._entry), params, lidar, imu, self._entry.gravity_up)


class EvalioOdometry:
    """A running evalio pipeline: scans go in as PointCloud2-shaped bytes (evalio's own fast converter)."""

    def __init__(self, cls: Any, params: dict[str, ParamValue], lidar: LidarSetup, imu: ImuSetup | None,
                 gravity_up: bool) -> None:
        from evalio import types as ty
        from evalio._cpp import helpers

        self._ty, self._helpers = ty, helpers
        self._lidar = lidar
        self._pipe = cls()
        unused = self._pipe.set_params(params)
        if unused:
            raise BaselineError(f"evalio did not use the parameters {sorted(unused)}")
        imu_t_lidar = np.eye(4) if imu is None else np.asarray(imu.imu_T_lidar, dtype=np.float64)
        if imu is not None:
            gravity = np.array([0.0, 0.0, 9.81 if gravity_up else -9.81])
            self._pipe.set_imu_params(ty.ImuParams(
                gyro=imu.gyro_noise, accel=imu.accel_noise, gyro_bias=imu.gyro_bias_walk,
                accel_bias=imu.accel_bias_walk, bias_init=imu.bias_init, gravity=gravity, rate=imu.rate_hz))
        self._pipe.set_lidar_params(ty.LidarParams(
            num_rows=lidar.rows, num_columns=lidar.columns, min_range=lidar.min_range_m,
            max_range=lidar.max_range_m, rate=lidar.rate_hz, model=lidar.model))
        self._pipe.set_imu_T_lidar(ty.SE3.from_mat(np.asfortranarray(imu_t_lidar)))
        self._imu_t_lidar = imu_t_lidar
        self._pipe.initialize()
        d = helpers.DataType
        kinds = {"<f4": d.FLOAT32, "<u2": d.UINT16}
        self._fields = [helpers.Field(name=n, datatype=kinds[GRID_DTYPE.fields[n][0].str],
                                      offset=GRID_DTYPE.fields[n][1]) for n in GRID_DTYPE.names]

    def add_imu(self, stamp: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        ty = self._ty
        self._pipe.add_imu(ty.ImuMeasurement(ty.Stamp.from_sec(stamp), np.asarray(gyro, np.float64),
                                             np.asarray(accel, np.float64)))

    def add_lidar(self, stamp: float, grid: np.ndarray) -> list[tuple[float, np.ndarray]]:
        rows, cols = self._lidar.rows, self._lidar.columns
        # The grid's bounds are what evalio indexes with row * columns + col; a wrong size corrupts its memory
        # instead of raising, so it is checked here, before the call.
        if grid.dtype != GRID_DTYPE or grid.shape != (rows * cols,):
            raise BaselineError(f"scan grid of shape {grid.shape} and dtype {grid.dtype} does not match the lidar "
                                f"setup ({rows} x {cols} of the grid layout)")
        if grid.size and int(grid["ring"].max()) >= rows:
            raise BaselineError(f"scan row {int(grid['ring'].max())} is outside the {rows} rows of the grid")
        ty, h = self._ty, self._helpers
        meta = h.PointCloudMetadata(stamp=ty.Stamp.from_sec(stamp), width=cols, height=rows,
                                    point_step=GRID_DTYPE.itemsize, row_step=GRID_DTYPE.itemsize * cols,
                                    is_bigendian=0, is_dense=0)
        scan = h.pc2_to_evalio(meta, self._fields, grid.tobytes())
        h.fill_col_row_major(scan)
        self._pipe.add_lidar(scan)
        return self._estimates()

    def finish(self) -> list[tuple[float, np.ndarray]]:
        return self._estimates()

    def _estimates(self) -> list[tuple[float, np.ndarray]]:
        return [(stamp.to_sec(), np.asarray(pose.to_mat()) @ self._imu_t_lidar)
                for stamp, pose in self._pipe.saved_estimates()]
