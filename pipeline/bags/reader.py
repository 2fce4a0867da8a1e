"""Open a TIERS bag (ROS1 .bag, ROS2 .db3/.mcap) and read typed frames by sensor, by time, or in order.

with open_bag("Indoor01.bag") as bag:
    cloud = bag.frame_at("OS0", bag.start + 3.0)          # nearest OS0 cloud to t, one chunk read
    for frame in bag.frames(["OS0", "Avia"], roles=("points", "imu")):
        ...
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from lidarbench.pipeline.bags import decode as dec
from lidarbench.pipeline.bags.backend import Backend
from lidarbench.pipeline.bags.frames import (
    DriverCloud,
    FixFrame,
    Frame,
    ImageFrame,
    ImuFrame,
    ImuSeries,
    OdometryFrame,
    PointFrame,
    PoseFrame,
    RawFrame,
)
from lidarbench.pipeline.bags.geodesy import geodetic_to_enu
from lidarbench.pipeline.bags.infer import (
    FIX,
    IMAGE,
    IMU,
    ODOM,
    POINTS,
    POSE,
    assign_topics,
    detect_release,
    is_livox,
    normalise_msgtype,
)
from lidarbench.pipeline.bags.topics import PSEUDO_SENSORS
from lidarbench.pipeline.bags.typestore import LIVOX_MSG, LIVOX_POINT, build_typestore, bundled_types
from lidarbench.pipeline.diagnostics import InputError
from lidarbench.pipeline.errors import NoSuchStreamError
from lidarbench.pipeline.manifest import Manifest, Release, load_manifest


@dataclass(frozen=True)
class StreamInfo:
    """One topic of the bag and what it was recognised as (sensor/role None when not recognised)."""

    topic: str
    msgtype: str
    sensor: str | None
    role: str | None
    count: int
    start: float | None
    end: float | None
    rate_hz: float | None
    inferred: bool
    # True when only the message type named the sensor (any PoseStamped is taken for MOCAP, any
    # NavSatFix for GNSS): no topic name, frame id or namespace said so.
    by_type: bool = False

    def to_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


@dataclass
class _Stream:
    """One topic; several connections when a bag has more than one publisher or recording session on it."""

    conns: list[Any]
    sensor: str | None
    role: str | None
    msgtype: str
    inferred: bool
    by_type: bool = False

    @property
    def conn(self) -> Any:
        return self.conns[0]


@dataclass(frozen=True)
class _Index:
    """A stream's record times in order, and for each the connection and its index in that connection."""

    times: np.ndarray  # int64 ns
    owner: np.ndarray  # position in _Stream.conns
    local: np.ndarray


class TiersBag:
    """An open bag. Times are float64 seconds (bag record time for indexing, header stamp in frames)."""

    def __init__(
        self,
        path: str | Path,
        *,
        manifest: Manifest | None = None,
        release: Release | None = None,
        topics: dict[str, tuple[str, str]] | None = None,
        bundled_msgs: bool = True,
    ) -> None:
        self.manifest = manifest or load_manifest()
        self._bundled = bundled_msgs
        self._backend = Backend(Path(path))
        self.path = self._backend.path
        self.fmt = self._backend.fmt
        try:
            self._setup(release, topics)
        except BaseException:
            self._backend.close()
            raise

    def _setup(self, release: Release | None, topics: dict[str, tuple[str, str]] | None) -> None:
        conns = self._backend.connections
        embedded = [
            (normalise_msgtype(c.msgtype), c.msgdef.data, "idl" if c.msgdef.format.name == "IDL" else "msg")
            for c in conns
            if c.msgdef is not None and c.msgdef.data
        ]
        self.typestore = build_typestore(self.fmt, embedded, bundled=self._bundled)
        self._livox_fast = {c.msgtype: _standard_livox(self.typestore, c.msgtype) for c in conns if is_livox(c.msgtype)}
        self.release: Release | None = release or detect_release({c.topic for c in conns}, self.manifest)
        by_topic: dict[str, Any] = {}
        grouped: dict[str, list[Any]] = {}
        for c in conns:
            by_topic.setdefault(c.topic, c)
            grouped.setdefault(c.topic, []).append(c)
        assignments = assign_topics(
            [(t, c.msgtype) for t, c in by_topic.items()],
            self.release,
            self.manifest,
            sample_cloud=lambda topic: self._sample_cloud(by_topic[topic]),
            sample_frame_id=lambda topic: self._sample_frame_id(by_topic[topic]),
            sample_livox_xyz=lambda topic: self._sample_livox_xyz(by_topic[topic]),
            overrides=topics,
        )
        self._streams = [
            _Stream(grouped[a.topic], a.sensor, a.role, normalise_msgtype(a.msgtype), a.inferred, a.by_type)
            for a in assignments
        ]
        self._by_topic = {s.conn.topic: s for s in self._streams}
        self._indexes: dict[str, _Index] = {}
        self._by_key = {(s.sensor, s.role): s for s in self._streams if s.sensor and s.role}
        self._enu_origin: dict[str, tuple[float, float, float]] = {}

    # -- context manager -----------------------------------------------------------------------------
    def __enter__(self) -> TiersBag:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        self._backend.close()

    def _index(self, s: _Stream) -> _Index:
        index = self._indexes.get(s.conn.topic)
        if index is None:
            parts = [self._backend.times(c) for c in s.conns]
            times = np.concatenate(parts) if len(parts) > 1 else parts[0]
            owner = np.repeat(np.arange(len(parts)), [p.size for p in parts])
            local = np.concatenate([np.arange(p.size) for p in parts])
            order = np.argsort(times, kind="stable")
            index = _Index(times[order], owner[order], local[order])
            self._indexes[s.conn.topic] = index
        return index

    def _times(self, s: _Stream) -> np.ndarray:
        return self._index(s).times

    def _raw(self, s: _Stream, index: int) -> tuple[int, bytes | memoryview]:
        ix = self._index(s)
        return self._backend.raw(s.conns[int(ix.owner[index])], int(ix.local[index]))

    # -- overview ------------------------------------------------------------------------------------
    @property
    def start(self) -> float:
        return self._backend.start_ns * 1e-9

    @property
    def end(self) -> float:
        return self._backend.end_ns * 1e-9

    @property
    def duration(self) -> float:
        return max(0.0, self.end - self.start)

    @property
    def compression(self) -> str:
        return self._backend.compression

    def streams(self) -> list[StreamInfo]:
        """Every topic of the bag, recognised or not."""
        return [self._info(s) for s in self._streams]

    @property
    def sensors(self) -> dict[str, list[StreamInfo]]:
        """The manifest sensors (plus MOCAP/GNSS) present, in manifest order, with their streams."""
        order = [s.name for s in self.manifest.sensors] + list(PSEUDO_SENSORS)
        out: dict[str, list[StreamInfo]] = {}
        for name in order:
            infos = [self._info(s) for s in self._streams if s.sensor == name and s.role]
            if infos:
                out[name] = infos
        return out

    def _info(self, s: _Stream) -> StreamInfo:
        times = self._times(s) * 1e-9
        n = times.size
        rate = (n - 1) / (times[-1] - times[0]) if n > 1 and times[-1] > times[0] else None
        return StreamInfo(
            s.conn.topic,
            s.msgtype,
            s.sensor,
            s.role,
            int(n),
            float(times[0]) if n else None,
            float(times[-1]) if n else None,
            float(rate) if rate else None,
            s.inferred,
            s.by_type,
        )

    def has(self, sensor: str, role: str = "points") -> bool:
        try:
            self._stream(sensor, role)
        except KeyError:
            return False
        return True

    # -- access by sensor ----------------------------------------------------------------------------
    def _sensor_name(self, sensor: str) -> str:
        if sensor.upper() in PSEUDO_SENSORS:
            return sensor.upper()
        return self.manifest.sensor(sensor).name

    def _stream(self, sensor: str, role: str) -> _Stream:
        # A topic name reaches its stream whatever it was recognised as (a generic bag's topics too);
        # the role is then the message type's, not asked for.
        by_topic = self._by_topic.get(sensor)
        if by_topic is not None:
            return by_topic
        name = self._sensor_name(sensor)
        try:
            return self._by_key[(name, role)]
        except KeyError:
            have = ", ".join(f"{s}/{r}" for s, r in self._by_key) or "none"
            raise NoSuchStreamError(f"{self.path.name} has no {role!r} stream for {name}; it has: {have}") from None

    def frame_id(self, sensor: str, role: str = "points") -> str:
        """The frame id of the stream's first message ("" for an empty stream or one without a header)."""
        return self._sample_frame_id(self._stream(sensor, role).conn)

    def stamps(self, sensor: str, role: str = "points") -> np.ndarray:
        """Record times (float64 s) of every message of the stream, from the bag index (no data read)."""
        return self._times(self._stream(sensor, role)) * 1e-9

    def count(self, sensor: str, role: str = "points") -> int:
        return int(self._times(self._stream(sensor, role)).size)

    def index_at(self, sensor: str, t: float, role: str = "points") -> int:
        """Index of the message whose record time is nearest to t (ties go to the earlier one)."""
        times = self._times(self._stream(sensor, role))
        if times.size == 0:
            raise NoSuchStreamError(f"{self.path.name}: stream {sensor}/{role} has no messages")
        t_ns = int(round(t * 1e9))
        i = int(np.searchsorted(times, t_ns))
        if i == times.size or (i > 0 and t_ns - times[i - 1] <= times[i] - t_ns):
            i -= 1
        return i

    def frame_at(self, sensor: str, t: float, role: str = "points") -> Frame:
        """The message of `sensor`/`role` nearest to time t, read from its own chunk only."""
        return self.frame(sensor, self.index_at(sensor, t, role), role)

    def frame(self, sensor: str, index: int, role: str = "points") -> Frame:
        """Message number `index` (negative counts from the end) of the stream."""
        s = self._stream(sensor, role)
        n = self._times(s).size
        if not -n <= index < n:
            raise IndexError(f"{sensor}/{role} has {n} messages; index {index} is out of range")
        index %= n
        t_ns, raw = self._raw(s, index)
        return self._decode(s, index, t_ns, raw)

    def driver_cloud_at(self, sensor: str, t: float, role: str = "points") -> DriverCloud | None:
        """The PointCloud2 message nearest to time t in its driver's layout, skipping the full-size normalised
        copy `frame_at` makes (15-30 ms for an OS0-128 frame), for callers that keep a few per cent of the
        points (the viewer). None for a stream that is not PointCloud2 (Livox CustomMsg: use `frame_at`)."""
        s = self._stream(sensor, role)
        if s.msgtype != POINTS:
            return None
        index = self.index_at(sensor, t, role)
        _, raw = self._raw(s, index)
        try:
            msg = self._deserialize(raw, s.conn.msgtype)
            stamp = msg.header.stamp
            points = dec.pointcloud2_view(msg)
        except Exception as err:  # a damaged message: name the place, as frame_at does
            raise InputError.single(
                f"cannot decode message {index} of {s.conn.topic} ({s.msgtype}): {err}", self.path
            ) from None
        return DriverCloud(s.sensor or "", index, int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), points)

    def imu_series(
        self, sensor: str, role: str = "imu", start: float | None = None, stop: float | None = None
    ) -> ImuSeries:
        """All IMU samples of a stream as arrays (one pass, no message objects)."""
        s = self._stream(sensor, role)
        if s.msgtype != IMU:
            raise NoSuchStreamError(f"{s.conn.topic} carries {s.msgtype}, not sensor_msgs/Imu")
        start_ns = None if start is None else int(round(start * 1e9))
        stop_ns = None if stop is None else int(round(stop * 1e9))
        stamps, rows, frame_id = [], [], ""
        try:
            for _, _, raw in self._backend.messages(s.conns, start_ns, stop_ns):
                stamp, frame_id, values = dec.imu_from_bytes(raw, self.fmt)
                stamps.append(stamp)
                rows.append(values)
        except (struct.error, ValueError, dec.DecodeError) as err:
            raise InputError.single(f"cannot decode {s.conn.topic}: {err}", self.path) from None
        v = np.array(rows, dtype=np.float64).reshape(-1, 37)
        orientation = v[:, 0:4].copy()
        orientation[v[:, 4] == -1.0] = np.nan  # REP 145: covariance[0] = -1 means no orientation
        return ImuSeries(
            sensor=s.sensor or "",
            role=role,
            topic=s.conn.topic,
            frame_id=frame_id,
            stamps=np.array(stamps, dtype=np.int64) * 1e-9,
            angular_velocity=v[:, 13:16].copy(),
            linear_acceleration=v[:, 25:28].copy(),
            orientation_xyzw=orientation,
        )

    def frames(
        self,
        sensors: Iterable[str] | None = None,
        roles: Iterable[str] = ("points",),
        start: float | None = None,
        stop: float | None = None,
    ) -> Iterator[Frame]:
        """Frames of the chosen sensors and roles in record-time order, from start (inclusive) to stop."""
        roles = tuple(roles)
        wanted = None if sensors is None else list(sensors)
        topics = {x for x in wanted or () if x in self._by_topic}
        names = None if wanted is None else {self._sensor_name(x) for x in wanted if x not in topics}
        chosen = [s for s in self._streams if s.conn.topic in topics
                  or (s.sensor and s.role in roles and (names is None or s.sensor in names))]
        if not chosen:
            return
        start_ns = None if start is None else int(round(start * 1e9))
        stop_ns = None if stop is None else int(round(stop * 1e9))
        counters = {id(s): 0 if start_ns is None else int(np.searchsorted(self._times(s), start_ns)) for s in chosen}
        conns = [c for s in chosen for c in s.conns]
        for conn, t_ns, raw in self._backend.messages(conns, start_ns, stop_ns):
            s = self._by_topic[conn.topic]
            index = counters[id(s)]
            counters[id(s)] = index + 1
            yield self._decode(s, index, t_ns, raw)

    # -- decoding ------------------------------------------------------------------------------------
    def _deserialize(self, raw: bytes, msgtype: str) -> Any:
        if self.fmt == "ros1":
            return self.typestore.deserialize_ros1(raw, msgtype)
        return self.typestore.deserialize_cdr(raw, msgtype)

    def _decode(self, s: _Stream, index: int, t_ns: int, raw: bytes) -> Frame:
        try:
            return self._decode_unchecked(s, index, t_ns, raw)
        except InputError:
            raise
        except Exception as err:  # a damaged message: name the place, keep the traceback out of the CLI
            raise InputError.single(
                f"cannot decode message {index} of {s.conn.topic} ({s.msgtype}): {err}", self.path
            ) from None

    def _decode_unchecked(self, s: _Stream, index: int, t_ns: int, raw: bytes) -> Frame:
        base = {
            "sensor": s.sensor or "",
            "role": s.role or "",
            "topic": s.conn.topic,
            "msgtype": s.msgtype,
            "bag_time": t_ns * 1e-9,
            "index": index,
        }
        if is_livox(s.msgtype):
            return self._livox_frame(s, raw, base)
        msg = self._deserialize(raw, s.conn.msgtype)
        header = getattr(msg, "header", None)
        stamp_ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec) if header else t_ns
        base.update(stamp=stamp_ns * 1e-9, frame_id=header.frame_id if header else "")
        decoder = _DECODERS.get(s.msgtype)
        if decoder is None:
            return RawFrame(message=msg, **base)
        return decoder(self, s, msg, stamp_ns, base)

    def _livox_message(self, conn: Any, raw: bytes) -> dec.LivoxMessage:
        if self._livox_fast.get(conn.msgtype):
            return dec.livox_from_bytes(raw, self.fmt)
        return dec.livox_from_message(self._deserialize(raw, conn.msgtype))

    def _livox_frame(self, s: _Stream, raw: bytes, base: dict[str, Any]) -> PointFrame:
        m = self._livox_message(s.conn, raw)
        base.update(stamp=m.stamp_ns * 1e-9, frame_id=m.frame_id)
        return PointFrame(
            points=dec.normalise_livox(m),
            raw=m.points,
            height=1,
            width=int(m.points.size),
            has_time=True,
            has_ring=True,
            **base,
        )

    def _fix_origin(self, s: _Stream, first: Any) -> tuple[float, float, float]:
        origin = self._enu_origin.get(s.conn.topic)
        if origin is None:
            if first is None:
                _, raw0 = self._raw(s, 0)
                first = self._deserialize(raw0, s.conn.msgtype)
            origin = (float(first.latitude), float(first.longitude), float(first.altitude))
            self._enu_origin[s.conn.topic] = origin
        return origin

    # -- sampling for topic inference ----------------------------------------------------------------
    def _sample_msg(self, conn: Any) -> Any | None:
        if self._backend.times(conn).size == 0:
            return None
        _, raw = self._backend.raw(conn, 0)
        if is_livox(conn.msgtype):
            return None
        return self._deserialize(raw, conn.msgtype)

    def _sample_cloud(self, conn: Any) -> tuple[np.ndarray, int, str]:
        msg = self._sample_msg(conn)
        if msg is None:
            return np.zeros(0, np.dtype([("x", "<f4")])), 1, ""
        return dec.pointcloud2_raw(msg), int(msg.height), msg.header.frame_id

    def _sample_livox_xyz(self, conn: Any) -> np.ndarray | None:
        if self._backend.times(conn).size == 0:
            return None
        _, raw = self._backend.raw(conn, 0)
        try:
            points = self._livox_message(conn, raw).points
        except Exception:  # no usable definition: inference falls back to order
            return None
        return np.stack([points["x"], points["y"], points["z"]], axis=1)

    def _sample_frame_id(self, conn: Any) -> str:
        if self._backend.times(conn).size == 0:
            return ""
        if is_livox(conn.msgtype):
            _, raw = self._backend.raw(conn, 0)
            try:
                return self._livox_message(conn, raw).frame_id
            except Exception:  # no usable definition: no frame id hint
                return ""
        try:
            msg = self._sample_msg(conn)
        except Exception:  # an undecodable type tells us nothing about its sensor
            return ""
        header = getattr(msg, "header", None)
        return header.frame_id if header is not None else ""


# -- per-type decoders ---------------------------------------------------------------------------------
def _vec3(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def _quat(q: Any) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], dtype=np.float64)


def _points(bag: TiersBag, s: _Stream, msg: Any, stamp_ns: int, base: dict[str, Any]) -> PointFrame:
    raw = dec.pointcloud2_raw(msg)
    points, has_time, has_ring = dec.normalise(raw, stamp_ns)
    return PointFrame(
        points=points,
        raw=raw,
        height=int(msg.height),
        width=int(msg.width),
        has_time=has_time,
        has_ring=has_ring,
        **base,
    )


def _imu(bag: TiersBag, s: _Stream, msg: Any, stamp_ns: int, base: dict[str, Any]) -> ImuFrame:
    no_orientation = float(msg.orientation_covariance[0]) == -1.0
    return ImuFrame(
        angular_velocity=_vec3(msg.angular_velocity),
        linear_acceleration=_vec3(msg.linear_acceleration),
        orientation_xyzw=None if no_orientation else _quat(msg.orientation),
        **base,
    )


def _pose(bag: TiersBag, s: _Stream, msg: Any, stamp_ns: int, base: dict[str, Any]) -> PoseFrame:
    return PoseFrame(position=_vec3(msg.pose.position), quaternion_xyzw=_quat(msg.pose.orientation), **base)


def _fix(bag: TiersBag, s: _Stream, msg: Any, stamp_ns: int, base: dict[str, Any]) -> FixFrame:
    origin = bag._fix_origin(s, msg if base["index"] == 0 else None)
    enu = geodetic_to_enu(msg.latitude, msg.longitude, msg.altitude, origin)
    return FixFrame(
        latitude=float(msg.latitude),
        longitude=float(msg.longitude),
        altitude=float(msg.altitude),
        status=int(msg.status.status),
        enu=np.asarray(enu, dtype=np.float64),
        origin_llh=origin,
        position_covariance=np.asarray(msg.position_covariance, dtype=np.float64).reshape(3, 3),
        **base,
    )


def _odometry(bag: TiersBag, s: _Stream, msg: Any, stamp_ns: int, base: dict[str, Any]) -> OdometryFrame:
    return OdometryFrame(
        child_frame_id=msg.child_frame_id,
        position=_vec3(msg.pose.pose.position),
        quaternion_xyzw=_quat(msg.pose.pose.orientation),
        linear_velocity=_vec3(msg.twist.twist.linear),
        angular_velocity=_vec3(msg.twist.twist.angular),
        **base,
    )


def _image(bag: TiersBag, s: _Stream, msg: Any, stamp_ns: int, base: dict[str, Any]) -> ImageFrame:
    return ImageFrame(image=dec.image_array(msg), encoding=msg.encoding, **base)


_DECODERS = {POINTS: _points, IMU: _imu, POSE: _pose, FIX: _fix, ODOM: _odometry, IMAGE: _image}


def _standard_livox(store: Any, msgtype: str) -> bool:
    """Whether the bag's CustomMsg definition is the standard one, so the byte-level decoder applies."""
    msgtype = normalise_msgtype(msgtype)
    ref = bundled_types()
    if msgtype not in store.fielddefs:
        return False
    package = msgtype.split("/")[0]

    def shape(defs: Any) -> list[tuple[str, str]]:
        return [(name, repr(desc).replace(package, "livox_ros_driver")) for name, desc in defs[1]]

    point_type = msgtype.replace("CustomMsg", "CustomPoint")
    return (
        shape(store.fielddefs[msgtype]) == shape(ref[LIVOX_MSG])
        and point_type in store.fielddefs
        and shape(store.fielddefs[point_type]) == shape(ref[LIVOX_POINT])
    )


def open_bag(
    path: str | Path,
    *,
    manifest: Manifest | None = None,
    release: Release | None = None,
    topics: dict[str, tuple[str, str]] | None = None,
    bundled_msgs: bool = True,
) -> TiersBag:
    """Open a ROS1 .bag, a ROS2 bag folder or a .db3/.mcap file. `release` forces a topic map; `topics`
    maps extra topic names to (sensor, role); `bundled_msgs=False` decodes livox messages only with the
    definitions embedded in the bag. Raises InputError with the file and problem when the bag cannot be
    read."""
    return TiersBag(path, manifest=manifest, release=release, topics=topics, bundled_msgs=bundled_msgs)
