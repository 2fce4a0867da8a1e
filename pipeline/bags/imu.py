"""The one way to read an IMU stream: `read_imu` gives an ImuSeries in SI units, sorted by stamp."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from lidarbench.pipeline.bags.frames import ImuSeries
from lidarbench.pipeline.errors import BagError

STANDARD_GRAVITY = 9.80665
MIN_SAMPLES = 3


class ImuError(BagError, ValueError):
    """A bag without a usable IMU stream of the sensor asked for. (A ValueError too, for older callers.)"""


def read_imu(bag: Any, sensor: str, start: float | None = None, stop: float | None = None) -> ImuSeries:
    """The IMU stream of `sensor` (key or name) of an open TiersBag, accelerations in m/s^2: the Livox driver
    publishes them in g, which shows as a magnitude near 1 instead of 9.8 (gravity is always there)."""
    try:
        series = bag.imu_series(sensor, start=start, stop=stop)
    except KeyError as exc:
        raise ImuError(f"{bag.path}: {exc.args[0]}") from None
    if len(series) < MIN_SAMPLES:
        raise ImuError(f"{bag.path}: too few IMU samples of {sensor} ({len(series)})")
    return in_si_units(series)


def in_si_units(series: ImuSeries) -> ImuSeries:
    """The series with accelerations in m/s^2 and samples in stamp order."""
    acc = np.asarray(series.linear_acceleration, dtype=np.float64)
    if series.accel_unit == "g" or (len(acc) and 0.5 < float(np.median(np.linalg.norm(acc, axis=1))) < 2.0):
        acc = acc * STANDARD_GRAVITY
    order = np.argsort(series.stamps, kind="stable")
    orientation = None if series.orientation_xyzw is None else series.orientation_xyzw[order]
    return replace(series, stamps=np.asarray(series.stamps, dtype=np.float64)[order],
                   angular_velocity=np.asarray(series.angular_velocity, dtype=np.float64)[order],
                   linear_acceleration=acc[order], orientation_xyzw=orientation, accel_unit="m/s^2")
