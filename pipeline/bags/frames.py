"""Typed frames decoded from bag messages: plain dataclasses of numpy arrays, no ROS types."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True)
class Frame:
    """What every decoded message carries. `stamp` is the header stamp and `bag_time` the time the message
    was recorded at (float64 s); `index` is the message's position in its stream."""

    sensor: str
    role: str
    topic: str
    msgtype: str
    stamp: float
    bag_time: float
    frame_id: str
    index: int


@dataclass(frozen=True, kw_only=True)
class PointFrame(Frame):
    """A lidar (or depth camera) cloud.

    `points` is NORMALISED_DTYPE (x, y, z, intensity float32; time float32 s relative to `stamp`; ring
    uint16, 0 where the sensor has none). `raw` is the message's own structured array (driver layout,
    read-only view of the message bytes). Organised clouds keep height x width (row-major in `points`)."""

    points: np.ndarray
    raw: np.ndarray
    height: int
    width: int
    has_time: bool
    has_ring: bool

    def __len__(self) -> int:
        return int(self.points.size)

    def xyz(self) -> np.ndarray:
        """(N, 3) float32 copy of the coordinates."""
        p = self.points
        return np.stack([p["x"], p["y"], p["z"]], axis=1)


@dataclass(frozen=True, kw_only=True)
class ImuFrame(Frame):
    angular_velocity: np.ndarray  # (3,) rad/s
    linear_acceleration: np.ndarray  # (3,) m/s^2
    orientation_xyzw: np.ndarray | None  # None when the driver publishes no orientation (covariance[0] = -1)


@dataclass(frozen=True, kw_only=True)
class PoseFrame(Frame):
    position: np.ndarray  # (3,)
    quaternion_xyzw: np.ndarray  # (4,)


@dataclass(frozen=True, kw_only=True)
class FixFrame(Frame):
    """A NavSatFix; `enu` is east/north/up metres from the first fix of the stream (`origin_llh`)."""

    latitude: float
    longitude: float
    altitude: float
    status: int
    enu: np.ndarray  # (3,)
    origin_llh: tuple[float, float, float]
    position_covariance: np.ndarray  # (3, 3)


@dataclass(frozen=True, kw_only=True)
class OdometryFrame(Frame):
    child_frame_id: str
    position: np.ndarray
    quaternion_xyzw: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray


@dataclass(frozen=True, kw_only=True)
class ImageFrame(Frame):
    """An image as HxW or HxWxC numpy array in the encoding's natural dtype (read-only view when possible)."""

    image: np.ndarray
    encoding: str


@dataclass(frozen=True, kw_only=True)
class RawFrame(Frame):
    """A message of a type this package does not decode: the rosbags message object."""

    message: object


@dataclass(frozen=True)
class ImuSeries:
    """Every IMU sample of one stream as arrays: header stamps (N,) float64 s, angular velocity (N, 3) rad/s and
    linear acceleration (N, 3), orientation (N, 4) xyzw with NaN rows where the driver publishes none (None
    when not read). The one IMU series of lidarbench: still detection (mapping), still moments
    (calibration) and the viewer's IMU plot all take it from `pipeline.bags.imu.read_imu`."""

    stamps: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    orientation_xyzw: np.ndarray | None = None
    sensor: str = ""
    role: str = "imu"
    topic: str = ""
    frame_id: str = ""
    accel_unit: str = "m/s^2"  # "g" for a raw Livox stream; read_imu converts to m/s^2

    def __len__(self) -> int:
        return int(self.stamps.size)


@dataclass(frozen=True)
class DriverCloud:
    """One PointCloud2 message as its driver laid it out: `points` is a structured view of the message bytes
    (fields x, y, z and whatever the driver adds), with no normalised copy; `stamp_ns` its header stamp."""

    sensor: str
    index: int
    stamp_ns: int
    points: np.ndarray
