"""Every lidar scan as the row-major rows x columns grid evalio's pipelines index (zeros where no return).

* Ouster clouds are organised (height x width, row-major): the grid is the cloud itself.
* A Velodyne cloud lists valid returns in firing order: row = ring, column = firing sequence, from the
  per-point time (the head turns at a constant rate), else from the azimuth.
* A Livox frame lists its points in emission order, round-robin over the emitter lines: row = line,
  column = the point's rank on its line. The grid width comes from the sensor's point rate with a margin;
  a frame with more points on a line than that is refused with the numbers, never passed on (evalio writes
  out of bounds on a grid that is too small)."""

from __future__ import annotations

import math

import numpy as np
from lidarbench.pipeline.bags.frames import PointFrame
from lidarbench.pipeline.baselines.base import GRID_DTYPE, LidarSetup
from lidarbench.pipeline.errors import BaselineError
from lidarbench.pipeline.manifest import Manifest

# VLP-16: one firing sequence of the 16 lasers every 55.296 us (VLP-16 manual), so 1808 columns at 10 Hz.
VLP16_SEQUENCE_S = 55.296e-6
LIVOX_LINES = 6  # Avia and Horizon: six emitters
LIVOX_MARGIN = 1.25  # grid width over the nominal points per line and frame (driver rates vary per frame)
# Minimum ranges of the drivers (the manifest's Table I gives only the maximum).
MIN_RANGE_M = {"OS0": 0.3, "OS1": 0.3, "Velo": 0.5, "Avia": 1.0, "Hori": 0.5}


def lidar_setup(manifest: Manifest, sensor: str, first: PointFrame) -> LidarSetup:
    """The grid layout of this lidar, from the manifest's Table I figures and the first scan of the bag."""
    s = manifest.sensor(sensor)
    rate = float(s.rate_hz or 10.0)
    has_time = bool(first.has_time and len(first) and float(np.ptp(first.points["time"])) > 0)
    common = dict(sensor=s.key, model=s.name, rate_hz=rate, min_range_m=MIN_RANGE_M.get(s.key, 0.5),
                  max_range_m=float(s.range_m or 100.0), has_time=has_time)
    if s.type == "solid-state":
        rows = max(LIVOX_LINES, int(first.points["ring"].max()) + 1 if len(first) else 0)
        columns = math.ceil(float(s.points_per_s or 240_000) / rate / rows * LIVOX_MARGIN)
        return LidarSetup(kind="livox", rows=rows, columns=columns, **common)
    if first.height > 1 and first.height * first.width == len(first):
        return LidarSetup(kind="ouster", rows=first.height, columns=first.width, **common)
    rows = int(s.channels or (int(first.points["ring"].max()) + 1))
    columns = int(round(1.0 / (rate * VLP16_SEQUENCE_S)))
    return LidarSetup(kind="velodyne", rows=rows, columns=columns, **common)


def to_grid(frame: PointFrame, setup: LidarSetup) -> np.ndarray:
    """The frame as a (rows * columns,) GRID_DTYPE array, row-major; BaselineError when it does not fit."""
    p = frame.points
    rows, cols = setup.rows, setup.columns
    where = f"{frame.topic} scan {frame.index}"
    if len(p) and int(p["ring"].max()) >= rows:
        raise BaselineError(f"{where}: ring/line {int(p['ring'].max())} is outside the {rows} rows of the "
                            f"{setup.model} grid")
    if setup.kind == "ouster":
        if frame.height != rows or frame.width != cols:
            raise BaselineError(f"{where}: {frame.height} x {frame.width} cloud, but the run started with "
                                f"{rows} x {cols}")
        grid = np.ascontiguousarray(p, dtype=GRID_DTYPE).copy()
        grid["ring"] = np.repeat(np.arange(rows, dtype=np.uint16), cols)
        return grid
    row = p["ring"].astype(np.int64)
    col = _velodyne_columns(p, setup) if setup.kind == "velodyne" else _rank_on_line(row, rows)
    if len(col) and int(col.max()) >= cols:
        line = int(row[int(np.argmax(col))])
        raise BaselineError(
            f"{where}: {int(col.max()) + 1} points on line {line}, more than the {cols} columns of the "
            f"{setup.model} grid ({setup.rows} lines x {cols}, from {setup.model}'s point rate with a "
            f"{LIVOX_MARGIN:g}x margin); the scan is not passed on")
    grid = np.zeros(rows * cols, GRID_DTYPE)
    flat = row * cols + col
    # Two returns in one cell (a Velodyne dual return): the first one is kept.
    _, first = np.unique(flat, return_index=True)
    for name in ("x", "y", "z", "intensity", "time"):
        grid[name][flat[first]] = p[name][first]
    grid["ring"] = np.repeat(np.arange(rows, dtype=np.uint16), cols)
    return grid


def _rank_on_line(row: np.ndarray, rows: int) -> np.ndarray:
    """0, 1, 2, ... per line, in the frame's (emission) order."""
    order = np.argsort(row, kind="stable")
    counts = np.bincount(row, minlength=rows)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.empty(len(row), np.int64)
    rank[order] = np.arange(len(row)) - np.repeat(starts, counts)
    return rank


def _velodyne_columns(p: np.ndarray, setup: LidarSetup) -> np.ndarray:
    cols = setup.columns
    if setup.has_time:
        col = np.floor(p["time"].astype(np.float64) * setup.rate_hz * cols).astype(np.int64)
    else:  # azimuth clockwise from the rear, as the driver fires
        az = np.mod(np.pi - np.arctan2(p["y"], p["x"]).astype(np.float64), 2 * np.pi)
        col = np.floor(az / (2 * np.pi) * cols).astype(np.int64)
    return np.clip(col, 0, cols - 1)
