"""Message -> numpy decoding without per-point Python: PointCloud2 by its PointFields, livox CustomMsg
straight from the serialised bytes, images by encoding."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from lidarbench.pipeline.bags.layouts import LIVOX_POINT_DTYPE, NORMALISED_DTYPE, Field, dtype_from_pointfields
from lidarbench.pipeline.bags.typestore import Format

_INTENSITY_NAMES = ("intensity", "reflectivity", "signal", "i")
_RING_NAMES = ("ring", "line", "channel", "laser_id")


class DecodeError(ValueError):
    """A message whose content contradicts its own description (sizes, fields)."""


# -- PointCloud2 ---------------------------------------------------------------------------------------
def pointcloud2_raw(msg: Any) -> np.ndarray:
    """The structured array of a sensor_msgs/PointCloud2 (a view of msg.data when rows are unpadded)."""
    fields = [Field(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    h, w, step, row_step = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    if step <= 0 or h * w == 0:
        return np.zeros(0, dtype_from_pointfields(fields, max(step, 1), bool(msg.is_bigendian)))
    dtype = dtype_from_pointfields(fields, step, bool(msg.is_bigendian))
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.ctypes.data % 8:
        # Field reads from a misaligned buffer take numpy's slow path; one memcpy is cheaper.
        data = data.copy()
    row_step = row_step or w * step
    if data.size < (h - 1) * row_step + w * step:
        raise DecodeError(f"PointCloud2 has {data.size} data bytes, {h}x{w} points of {step} bytes need more")
    if row_step == w * step:
        return np.frombuffer(data, dtype=dtype, count=h * w)
    rows = data[: h * row_step].reshape(h, row_step)[:, : w * step]
    return np.frombuffer(np.ascontiguousarray(rows), dtype=dtype, count=h * w)


def pointcloud2_view(msg: Any) -> np.ndarray:
    """The PointCloud2's points as a structured view of its bytes, unaligned as they come (a caller that keeps
    only a few records copies just those); padded rows fall back to `pointcloud2_raw`."""
    h, w, step = int(msg.height), int(msg.width), int(msg.point_step)
    row_step = int(msg.row_step) or w * step
    data = np.asarray(msg.data, dtype=np.uint8)
    if step <= 0 or h * w == 0 or row_step != w * step or data.size < h * w * step:
        return pointcloud2_raw(msg)
    fields = [Field(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    return np.frombuffer(data, dtype_from_pointfields(fields, step, bool(msg.is_bigendian)), count=h * w)


def _time_seconds(raw: np.ndarray, stamp_ns: int) -> np.ndarray | None:
    names = raw.dtype.names or ()
    if "t" in names:  # Ouster: ns since the scan start (the stamp)
        t = raw["t"]
        if t.dtype.kind in "iu" or float(np.max(t, initial=0)) > 1e3:
            return np.multiply(t, np.float32(1e-9), dtype=np.float32)
        return t.astype(np.float32)
    if "time" in names:
        t = raw["time"]
        if t.dtype.kind in "iu":
            return (t * 1e-9).astype(np.float32)
        if t.dtype.itemsize == 8 and float(np.max(t, initial=0)) > 1e8:  # absolute seconds
            return (t - stamp_ns * 1e-9).astype(np.float32)
        return t.astype(np.float32)
    if "timestamp" in names:  # absolute float64 s (Hesai/RoboSense style)
        return (raw["timestamp"] - stamp_ns * 1e-9).astype(np.float32)
    if "offset_time" in names:
        return (raw["offset_time"] * 1e-9).astype(np.float32)
    return None


def normalise(raw: np.ndarray, stamp_ns: int) -> tuple[np.ndarray, bool, bool]:
    """NORMALISED_DTYPE copy of any structured cloud with x, y, z; returns (points, has_time, has_ring)."""
    names = raw.dtype.names or ()
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise DecodeError(f"cloud has no {', '.join(missing)} field(s); fields: {', '.join(names)}")
    out = np.empty(raw.size, NORMALISED_DTYPE)
    for c in "xyz":
        out[c] = raw[c]
    intensity = next((n for n in _INTENSITY_NAMES if n in names), None)
    out["intensity"] = raw[intensity] if intensity else 0.0
    t = _time_seconds(raw, stamp_ns)
    out["time"] = 0.0 if t is None else t
    ring = next((n for n in _RING_NAMES if n in names), None)
    out["ring"] = raw[ring] if ring else 0
    return out, t is not None, ring is not None


# -- livox CustomMsg -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class LivoxMessage:
    stamp_ns: int
    frame_id: str
    timebase: int
    lidar_id: int
    points: np.ndarray  # LIVOX_POINT_DTYPE


_LIVOX_CDR_STRIDE = 20


def livox_from_bytes(raw: bytes | memoryview, fmt: Format) -> LivoxMessage:
    """Decode a serialised livox_ros_driver/CustomMsg of the standard definition without building one
    Python object per point (ROS1: packed 19-byte points; CDR: 20-byte stride)."""
    buf = memoryview(raw)
    try:
        if fmt == "ros1":
            _seq, sec, nsec, flen = struct.unpack_from("<IIII", buf, 0)
            pos = 16 + flen
            frame_id = bytes(buf[16:pos]).decode("utf-8", "replace")
            timebase, _num, lidar_id = struct.unpack_from("<QIB", buf, pos)
            pos += 8 + 4 + 1 + 3
            (n,) = struct.unpack_from("<I", buf, pos)
            pos += 4
            stride = LIVOX_POINT_DTYPE.itemsize
        else:
            if bytes(buf[:2]) not in (b"\x00\x01", b"\x00\x00"):
                raise DecodeError("CustomMsg is big-endian CDR; only little-endian is supported")
            body = buf[4:]
            sec, nsec, flen = struct.unpack_from("<iII", body, 0)
            pos = 12 + flen
            frame_id = bytes(body[12 : pos - 1]).decode("utf-8", "replace")
            pos = (pos + 7) & ~7
            timebase, _num, lidar_id = struct.unpack_from("<QIB", body, pos)
            pos = (pos + 8 + 4 + 1 + 3 + 3) & ~3
            (n,) = struct.unpack_from("<I", body, pos)
            pos += 4
            buf, stride = body, _LIVOX_CDR_STRIDE
    except struct.error as err:
        raise DecodeError(f"CustomMsg is truncated: {err}") from None
    need = pos + (n - 1) * stride + LIVOX_POINT_DTYPE.itemsize if n else pos
    if len(buf) < need:
        raise DecodeError(f"CustomMsg declares {n} points but has {len(buf)} bytes (needs {need})")
    points = np.ndarray((n,), LIVOX_POINT_DTYPE, buffer=buf, offset=pos, strides=(stride,))
    return LivoxMessage(int(sec) * 1_000_000_000 + int(nsec), frame_id, int(timebase), int(lidar_id), points)


def livox_from_message(msg: Any) -> LivoxMessage:
    """Slow path for CustomMsg definitions that differ from the standard one (via rosbags objects)."""
    pts = np.zeros(len(msg.points), LIVOX_POINT_DTYPE)
    for name in LIVOX_POINT_DTYPE.names:
        if msg.points and hasattr(msg.points[0], name):
            pts[name] = [getattr(p, name) for p in msg.points]
    stamp = msg.header.stamp
    return LivoxMessage(
        int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
        msg.header.frame_id,
        int(msg.timebase),
        int(getattr(msg, "lidar_id", 0)),
        pts,
    )


def normalise_livox(m: LivoxMessage) -> np.ndarray:
    """NORMALISED_DTYPE of a livox frame: reflectivity as intensity, line as ring, time relative to the
    stamp (the driver stamps the frame with its timebase; a timebase in another clock is ignored)."""
    p = m.points
    out = np.empty(p.size, NORMALISED_DTYPE)
    for c in "xyz":
        out[c] = p[c]
    out["intensity"] = p["reflectivity"]
    shift = m.timebase - m.stamp_ns
    shift = shift if abs(shift) < 1_000_000_000 else 0
    out["time"] = (p["offset_time"].astype(np.int64) + shift) * 1e-9
    out["ring"] = p["line"]
    return out


# -- images --------------------------------------------------------------------------------------------
_ENCODINGS: dict[str, tuple[str, int]] = {
    "mono8": ("u1", 1),
    "8UC1": ("u1", 1),
    "mono16": ("u2", 1),
    "16UC1": ("u2", 1),
    "16SC1": ("i2", 1),
    "32SC1": ("i4", 1),
    "32FC1": ("f4", 1),
    "64FC1": ("f8", 1),
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "8UC3": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
    "8UC4": ("u1", 4),
    "rgb16": ("u2", 3),
    "bgr16": ("u2", 3),
    "16UC3": ("u2", 3),
    "32FC3": ("f4", 3),
    "yuv422": ("u1", 2),
    "8UC2": ("u1", 2),
}


def image_array(msg: Any) -> np.ndarray:
    """HxW (one channel) or HxWxC array of a sensor_msgs/Image."""
    try:
        kind, channels = _ENCODINGS[msg.encoding]
    except KeyError:
        raise DecodeError(f"image encoding {msg.encoding!r} is not supported; known: {', '.join(_ENCODINGS)}") from None
    dtype = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * channels * dtype.itemsize
    step = step or row
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < row or data.size < (h - 1) * step + row:
        raise DecodeError(f"image {h}x{w} {msg.encoding} with step {step} needs more than {data.size} bytes")
    if step == row:
        flat = np.frombuffer(data, dtype=dtype, count=h * w * channels)
    else:
        rows = np.ascontiguousarray(data[: h * step].reshape(h, step)[:, :row])
        flat = np.frombuffer(rows, dtype=dtype)
    shape = (h, w) if channels == 1 else (h, w, channels)
    return flat.reshape(shape)


# -- sensor_msgs/Imu -----------------------------------------------------------------------------------
_IMU_DOUBLES = 37  # orientation 4, covariance 9, angular velocity 3, covariance 9, acceleration 3, covariance 9


def imu_from_bytes(raw: bytes | memoryview, fmt: Format) -> tuple[int, str, np.ndarray]:
    """(stamp ns, frame id, the 37 float64 of a serialised sensor_msgs/Imu) without a message object."""
    buf = memoryview(raw)
    if fmt == "ros1":
        _seq, sec, nsec, flen = struct.unpack_from("<IIII", buf, 0)
        frame = bytes(buf[16 : 16 + flen])
        pos = 16 + flen
    else:
        body = buf[4:]
        sec, nsec, flen = struct.unpack_from("<iII", body, 0)
        frame = bytes(body[12 : 12 + flen - 1])
        pos = 4 + ((12 + flen + 7) & ~7)
    values = np.frombuffer(buf, dtype="<f8", count=_IMU_DOUBLES, offset=pos)
    return int(sec) * 1_000_000_000 + int(nsec), frame.decode("utf-8", "replace"), values
