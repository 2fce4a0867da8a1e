"""One open bag for one viewer tab: frame stamps per (sensor, role), nearest frames, IMU series.

Wraps pipeline.bags.open_bag; sensors are named by their manifest key (OS0, Velo, ...)."""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.manifest import Manifest

IMAGE_ROLES = ("range_image", "reflectivity_image", "color_image", "fisheye1_image")


@dataclass(frozen=True)
class RawCloud:
    """One lidar message for display. `points` is the driver's own layout (a view of the message
    bytes; fields x, y, z and whatever the driver adds) when `normalised` is False, else the
    bags' NORMALISED_DTYPE. Display needs a few per cent of the points: prepare_cloud picks them
    first and normalises only those (pipeline.bags.decode.normalise on the subset)."""

    sensor: str
    stamp: float  # header stamp, s
    stamp_ns: int
    points: np.ndarray
    normalised: bool


@dataclass(frozen=True)
class ImuSeries:
    """IMU samples of one sensor: stamps (N,), angular velocity (N,3) rad/s, acceleration (N,3) m/s^2."""

    sensor: str
    stamps: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray


def _vector(sample: Any, *names: str) -> np.ndarray:
    for name in names:
        value = getattr(sample, name, None)
        if value is not None:
            return np.asarray(value, dtype=np.float64).reshape(-1)[:3]
    return np.full(3, np.nan)


class SequenceSource:
    """Frames of one bag on demand. Thread-safe: one lock around the reader."""

    def __init__(self, path: Path, manifest: Manifest) -> None:
        from lidarbench.pipeline.bags.reader import open_bag

        self.path = Path(path)
        self._manifest = manifest
        self._stack = contextlib.ExitStack()
        self._bag = self._stack.enter_context(open_bag(self.path))
        self._lock = threading.Lock()
        self._stamps: dict[tuple[str, str], np.ndarray] = {}
        self._names: dict[str, str] = {}
        for sensor in self._sensor_names():
            try:
                self._names[manifest.sensor(sensor).key] = sensor
            except KeyError:
                continue
        self.start = float(self._bag.start)
        self.end = float(self._bag.end)

    def _sensor_names(self) -> list[str]:
        sensors = self._bag.sensors
        if isinstance(sensors, dict):
            return [str(k) for k in sensors]
        return [str(getattr(s, "name", s)) for s in sensors]

    def close(self) -> None:
        self._stack.close()

    @property
    def sensors(self) -> list[str]:
        """Keys of the sensors in the bag, in manifest order."""
        order = [s.key for s in self._manifest.sensors]
        return sorted(self._names, key=lambda k: order.index(k) if k in order else 99)

    def label(self, key: str) -> str:
        """A sensor's display name: the key, with the model where it says more ("OS0 · OS0-128")."""
        try:
            name = self._manifest.sensor(key).name
        except KeyError:
            return key
        return key if name.lower() == key.lower() else f"{key} · {name}"

    def imu_keys(self) -> list[str]:
        return [k for k in self.sensors if self.has(k, "imu")]

    def lidars(self) -> list[str]:
        return [k for k in self.sensors if self._manifest.sensor(k).is_lidar and self.has(k, "points")]

    def has(self, key: str, role: str) -> bool:
        return len(self.stamps(key, role)) > 0

    def stamps(self, key: str, role: str = "points") -> np.ndarray:
        cache_key = (key, role)
        if cache_key not in self._stamps:
            name = self._names.get(key)
            values = np.zeros(0)
            if name is not None:
                with self._lock:
                    try:
                        values = np.asarray(self._bag.stamps(name, role), dtype=np.float64)
                    except KeyError:
                        values = np.zeros(0)
            self._stamps[cache_key] = np.sort(values)
        return self._stamps[cache_key]

    def nearest_stamp(self, key: str, t: float) -> float:
        """Record time of the message frame_at/cloud pick for t (nearest; the earlier on a tie)."""
        stamps = self.stamps(key)
        if len(stamps) == 0:
            return float("nan")
        i = int(np.searchsorted(stamps, t))
        if i == len(stamps) or (i > 0 and t - stamps[i - 1] <= stamps[i] - t):
            i -= 1
        return float(stamps[i])

    def cloud(self, key: str, t: float) -> RawCloud:
        """The lidar message nearest to t, decoded as little as possible (see RawCloud)."""
        name = self._names[key]
        with self._lock:
            raw = self._driver_cloud(name, t)
            if raw is not None:
                return RawCloud(key, raw[0] * 1e-9, raw[0], raw[1], normalised=False)
            frame = self._bag.frame_at(name, t, role="points")
        stamp = float(frame.stamp)
        return RawCloud(key, stamp, int(round(stamp * 1e9)), frame.points, normalised=True)

    def _driver_cloud(self, name: str, t: float) -> tuple[int, np.ndarray] | None:
        """(stamp ns, driver-layout array) of a PointCloud2 message, skipping the full-size
        normalised copy frame_at makes (15-30 ms for an OS0-128 frame). It uses the reader's
        message access below its public frame API; None (frame_at is used) for Livox streams or
        when the reader does not offer it."""
        from lidarbench.pipeline.bags.infer import POINTS

        bag = self._bag
        try:
            stream = bag._stream(name, "points")
            if stream.msgtype != POINTS:
                return None
            index = bag.index_at(name, t, "points")
            _, data = bag._raw(stream, index)
            msgtype = stream.conn.msgtype
        except AttributeError:
            return None
        try:
            msg = bag._deserialize(data, msgtype)
            stamp = msg.header.stamp
            return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), _cloud_view(msg)
        except Exception as exc:  # a damaged message: name it, as frame_at would
            raise ValueError(f"{self.path.name}: cannot decode message {index} of {stream.conn.topic}: {exc}") from None

    def frame(self, key: str, t: float, role: str = "points") -> Any:
        """The frame nearest to t (a cloud frame with .stamp/.points, or an image frame)."""
        with self._lock:
            return self._bag.frame_at(self._names[key], t, role=role)

    def image_roles(self) -> list[tuple[str, str]]:
        """(sensor key, role) pairs with images in this bag."""
        return [(k, r) for k in self.sensors for r in IMAGE_ROLES if self.has(k, r)]

    def imu(self, key: str) -> ImuSeries | None:
        """All IMU samples of a sensor (role "imu"), or None when the bag has none."""
        name = self._names.get(key)
        if name is None or not self.has(key, "imu"):
            return None
        stamps, gyro, accel = [], [], []
        with self._lock:
            for sample in self._bag.frames([name], roles=("imu",)):
                stamps.append(float(sample.stamp))
                gyro.append(_vector(sample, "angular_velocity", "gyro"))
                accel.append(_vector(sample, "linear_acceleration", "accel"))
        if not stamps:
            return None
        return ImuSeries(key, np.array(stamps), np.array(gyro), np.array(accel))


def _cloud_view(msg: Any) -> np.ndarray:
    """The PointCloud2's points as a structured view of its bytes, unaligned as they come: the
    viewer copies only the records it keeps (playback.gather_rows), so the aligned copy of the
    whole message pointcloud2_raw makes is skipped. Padded rows: pointcloud2_raw."""
    from lidarbench.pipeline.bags.decode import pointcloud2_raw
    from lidarbench.pipeline.bags.layouts import Field, dtype_from_pointfields

    h, w, step = int(msg.height), int(msg.width), int(msg.point_step)
    row_step = int(msg.row_step) or w * step
    data = np.asarray(msg.data, dtype=np.uint8)
    if step <= 0 or h * w == 0 or row_step != w * step or data.size < h * w * step:
        return pointcloud2_raw(msg)
    fields = [Field(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    return np.frombuffer(data, dtype_from_pointfields(fields, step, bool(msg.is_bigendian)), count=h * w)


def image_to_rgb(image: Any) -> np.ndarray:
    """An image frame (array, or object with .image/.data) as (H, W, 3) uint8 for the GUI: 16-bit
    and float images are stretched between their 1st and 99th percentile."""
    arr = np.asarray(getattr(image, "image", getattr(image, "data", image)))
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.dtype != np.uint8:
        a = arr.astype(np.float32)
        finite = a[np.isfinite(a)]
        lo, hi = (np.percentile(finite, [1, 99]) if finite.size else (0.0, 1.0))
        arr = (np.clip((a - lo) / max(hi - lo, 1e-9), 0, 1) * 255).astype(np.uint8)
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    return np.ascontiguousarray(arr[:, :, :3])
