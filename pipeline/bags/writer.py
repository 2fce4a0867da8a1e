"""Write ROS1/ROS2 bags in the TIERS layouts (topic names of a release, driver point layouts).

Serialisation is built from the numpy arrays' bytes: PointCloud2 data is one memcpy, and livox CustomMsg
points are appended as a packed block after the rosbags-serialised message head instead of going
through rosbags' per-point serialiser."""

from __future__ import annotations

import struct
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
from lidarbench.pipeline.bags.layouts import LIVOX_POINT_DTYPE, pointfields
from lidarbench.pipeline.bags.topics import TopicMap
from lidarbench.pipeline.bags.typestore import LIVOX_MSG, Format, build_typestore
from lidarbench.pipeline.errors import BagError
from lidarbench.pipeline.manifest import Manifest, Release, load_manifest

Storage = Literal["sqlite3", "mcap"]

# ROS2 CDR pads each CustomPoint (19 bytes) to the 4-byte alignment of the next point's offset_time.
_LIVOX_CDR_STRIDE = 20


def topic_for(release: Release, sensor: str, role: str, manifest: Manifest | None = None) -> str:
    """The topic a release uses for (sensor, role); `sensor` is a Table I name, a key, MOCAP or GNSS."""
    return TopicMap.from_manifest(release, manifest).topic(sensor, role)


def _ns(stamp: float) -> int:
    return int(round(stamp * 1e9))


def _vec(types: dict, values: Any) -> Any:
    x, y, z = (float(v) for v in values)
    return types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _quat(types: dict, xyzw: Any) -> Any:
    x, y, z, w = (float(v) for v in xyzw)
    return types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def _vector(types: dict, values: Any) -> Any:
    x, y, z = (float(v) for v in values)
    return types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _point(types: dict, values: Any) -> Any:
    x, y, z = (float(v) for v in values)
    return types["geometry_msgs/msg/Point"](x=x, y=y, z=z)


class BagWriter:
    """Context manager writing one bag. Connections are created on a topic's first message.

    `fmt` 'ros1' writes a chunked .bag (uncompressed unless `compression` is 'lz4' or 'bz2'); 'ros2' writes
    a rosbag2 folder (`storage` sqlite3 or mcap). `topics` renames streams: {(sensor, role): topic}."""

    def __init__(
        self,
        path: str | Path,
        release: Release = "enhanced",
        fmt: Format = "ros1",
        *,
        compression: Literal["lz4", "bz2"] | None = None,
        storage: Storage = "sqlite3",
        manifest: Manifest | None = None,
        chunk_threshold: int | None = None,
        topics: dict[tuple[str, str], str] | None = None,
    ) -> None:
        if fmt not in ("ros1", "ros2"):
            raise BagError(f"unknown bag format {fmt!r}; expected 'ros1' or 'ros2'")
        self.path = Path(path)
        self.release = release
        self.fmt = fmt
        self.manifest = manifest or load_manifest()
        self.topics = TopicMap.from_manifest(release, self.manifest, overrides=topics)
        self.typestore = build_typestore(fmt)
        self._types = self.typestore.types
        self._writer = self._make_writer(compression, storage, chunk_threshold)
        self._connections: dict[str, Any] = {}
        self._seq: dict[str, int] = {}
        self._frames = {e.sensor: e.frame_id for e in self.manifest.extrinsics["published"]}

    def _make_writer(self, compression: str | None, storage: Storage, chunk_threshold: int | None) -> Any:
        if self.fmt == "ros1":
            from lidarbench.pipeline.bags.rosbag1_out import Rosbag1Writer

            writer = Rosbag1Writer(self.path)
            if compression:
                writer.set_compression(Rosbag1Writer.CompressionFormat[compression.upper()])
            if chunk_threshold:
                writer.chunk_threshold = chunk_threshold
            return writer
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(self.path, version=Writer2.VERSION_LATEST, storage_plugin=plugin)
        if compression:
            from rosbags.rosbag2 import CompressionFormat, CompressionMode

            writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
        return writer

    # -- context manager ---------------------------------------------------------------------------
    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    # -- plumbing ----------------------------------------------------------------------------------
    def _connection(self, topic: str, msgtype: str) -> Any:
        conn = self._connections.get(topic)
        if conn is None:
            if self.fmt == "ros1":
                msgdef, md5 = self.typestore.generate_msgdef(msgtype)
                conn = self._writer.add_connection(topic, msgtype, msgdef=msgdef, md5sum=md5)
            else:
                conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
            self._connections[topic] = conn
        elif conn.msgtype != msgtype:
            raise ValueError(f"topic {topic} already carries {conn.msgtype}, cannot write {msgtype}")
        return conn

    def _header(self, topic: str, stamp: float, frame_id: str) -> Any:
        ns = _ns(stamp)
        t = self._types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if self.fmt == "ros1":
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return self._types["std_msgs/msg/Header"](seq=seq, stamp=t, frame_id=frame_id)
        return self._types["std_msgs/msg/Header"](stamp=t, frame_id=frame_id)

    def _serialize(self, msg: Any, msgtype: str) -> memoryview | bytes:
        if self.fmt == "ros1":
            return self.typestore.serialize_ros1(msg, msgtype)
        return self.typestore.serialize_cdr(msg, msgtype)

    def _frame(self, sensor: str, frame_id: str | None) -> str:
        if frame_id is not None:
            return frame_id
        return self._frames.get(self.topics.sensor_name(sensor), sensor.lower())

    def write_message(self, topic: str, msgtype: str, stamp: float, msg: Any) -> None:
        """Write any rosbags message object (for types this class has no helper for)."""
        self.write_raw(topic, msgtype, stamp, self._serialize(msg, msgtype))

    def write_raw(self, topic: str, msgtype: str, stamp: float, data: bytes | memoryview) -> None:
        """Write already serialised bytes (ROS1 or CDR, matching this writer's format)."""
        self._writer.write(self._connection(topic, msgtype), _ns(stamp), data)

    def write_parts(self, topic: str, msgtype: str, stamp: float, parts: list[bytes | memoryview]) -> None:
        """Write a serialised message given as consecutive parts (large payloads are not joined in ROS1)."""
        conn = self._connection(topic, msgtype)
        if self.fmt == "ros1":
            self._writer.write_parts(conn, _ns(stamp), parts)
        else:
            self._writer.write(conn, _ns(stamp), b"".join(parts))

    # -- message helpers ---------------------------------------------------------------------------
    def pointcloud2(
        self,
        sensor: str,
        stamp: float,
        points: np.ndarray,
        frame_id: str | None = None,
        height: int = 1,
        *,
        role: str = "points",
    ) -> None:
        """A sensor_msgs/PointCloud2 from a structured array in the sensor's driver layout (or any
        structured dtype with PointField-compatible members). height > 1 makes an organised cloud."""
        if points.dtype.names is None:
            raise TypeError("points must be a structured array (see pipeline.bags.layouts)")
        n = points.size
        if height < 1 or n % height:
            raise ValueError(f"{n} points cannot form {height} rows")
        width = n // height
        topic = self.topics.topic(sensor, role)
        t = self._types
        fields = [
            t["sensor_msgs/msg/PointField"](name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
            for f in pointfields(points.dtype)
        ]
        data = np.ascontiguousarray(points).reshape(-1).view(np.uint8)
        msg = t["sensor_msgs/msg/PointCloud2"](
            header=self._header(topic, stamp, self._frame(sensor, frame_id)),
            height=height,
            width=width,
            fields=fields,
            is_bigendian=False,
            point_step=points.dtype.itemsize,
            row_step=points.dtype.itemsize * width,
            data=np.zeros(0, np.uint8),
            is_dense=height == 1,
        )
        # Serialised with empty data, the message ends in uint32 length 0 + the is_dense byte (ROS1 and
        # CDR alike: uint8 sequences and bools need no alignment); the points go in between, uncopied.
        empty = bytes(self._serialize(msg, "sensor_msgs/msg/PointCloud2"))
        parts = [empty[:-5], struct.pack("<I", data.size), memoryview(data), empty[-1:]]
        self.write_parts(topic, "sensor_msgs/msg/PointCloud2", stamp, parts)

    def livox(
        self,
        sensor: str,
        stamp: float,
        points: np.ndarray,
        frame_id: str | None = None,
        timebase_ns: int | None = None,
        *,
        lidar_id: int = 0,
    ) -> None:
        """A livox_ros_driver/CustomMsg; `points` in LIVOX_POINT_DTYPE (offset_time ns from timebase)."""
        if points.dtype != LIVOX_POINT_DTYPE:
            points = _to_livox(points)
        topic = self.topics.topic(sensor, "points")
        timebase = _ns(stamp) if timebase_ns is None else int(timebase_ns)
        head_msg = self._types[LIVOX_MSG](
            header=self._header(topic, stamp, self._frame(sensor, frame_id)),
            timebase=timebase,
            point_num=points.size,
            lidar_id=lidar_id,
            rsvd=np.zeros(3, np.uint8),
            points=[],
        )
        head = bytes(self._serialize(head_msg, LIVOX_MSG))
        # The empty points array serialises as a trailing uint32 count 0; replace it with the real count.
        body = _livox_points_bytes(points, self.fmt)
        self.write_parts(topic, LIVOX_MSG, stamp, [head[:-4], struct.pack("<I", points.size), body])

    def imu(
        self,
        sensor: str,
        stamp: float,
        angular_velocity: Any,
        linear_acceleration: Any,
        orientation_xyzw: Any = None,
        frame_id: str | None = None,
        role: str = "imu",
    ) -> None:
        """A sensor_msgs/Imu (rad/s, m/s^2). Without orientation, covariance[0] = -1 as REP 145 says."""
        t = self._types
        topic = self.topics.topic(sensor, role)
        cov_o = np.zeros(9)
        if orientation_xyzw is None:
            orientation_xyzw, cov_o[0] = (0.0, 0.0, 0.0, 1.0), -1.0
        msg = t["sensor_msgs/msg/Imu"](
            header=self._header(topic, stamp, self._frame(sensor, frame_id)),
            orientation=_quat(t, orientation_xyzw),
            orientation_covariance=cov_o,
            angular_velocity=_vec(t, angular_velocity),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=_vec(t, linear_acceleration),
            linear_acceleration_covariance=np.zeros(9),
        )
        self.write_message(topic, "sensor_msgs/msg/Imu", stamp, msg)

    def pose(
        self,
        stamp: float,
        position: Any,
        quaternion_xyzw: Any,
        frame_id: str = "world",
        *,
        sensor: str = "MOCAP",
        role: str = "pose",
    ) -> None:
        """A geometry_msgs/PoseStamped (the MOCAP topic by default)."""
        t = self._types
        topic = self.topics.topic(sensor, role)
        pose = t["geometry_msgs/msg/Pose"](position=_point(t, position), orientation=_quat(t, quaternion_xyzw))
        msg = t["geometry_msgs/msg/PoseStamped"](header=self._header(topic, stamp, frame_id), pose=pose)
        self.write_message(topic, "geometry_msgs/msg/PoseStamped", stamp, msg)

    def transforms(self, topic: str, stamp: float, transforms: list[tuple[str, str, Any, Any]]) -> None:
        """A tf2_msgs/TFMessage on `topic` (/tf or /tf_static): (parent, child, translation, quaternion xyzw)
        per transform, each stamped `stamp`."""
        from lidarbench.pipeline.bags.poses import TF_DEFINITION, TF_TYPE

        if TF_TYPE not in self.typestore.fielddefs:  # the ROS1 store has no tf2_msgs
            from rosbags.typesys import get_types_from_msg

            self.typestore.register(get_types_from_msg(TF_DEFINITION, TF_TYPE))
            self._types = self.typestore.types
        t = self._types
        items = [
            t["geometry_msgs/msg/TransformStamped"](
                header=self._header(topic, stamp, parent), child_frame_id=child,
                transform=t["geometry_msgs/msg/Transform"](translation=_vector(t, xyz), rotation=_quat(t, q)))
            for parent, child, xyz, q in transforms
        ]
        self.write_message(topic, TF_TYPE, stamp, t[TF_TYPE](transforms=items))

    def navsatfix(
        self,
        stamp: float,
        latitude: float,
        longitude: float,
        altitude: float,
        frame_id: str = "gps",
        role: str = "fix",
        *,
        sensor: str = "GNSS",
        covariance: Any = None,
        status: int = 2,
    ) -> None:
        """A sensor_msgs/NavSatFix (degrees, metres above the WGS84 ellipsoid); status 2 = GBAS fix (RTK)."""
        t = self._types
        topic = self.topics.topic(sensor, role)
        cov = np.zeros(9) if covariance is None else np.asarray(covariance, float).reshape(9)
        msg = t["sensor_msgs/msg/NavSatFix"](
            header=self._header(topic, stamp, frame_id),
            status=t["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
            latitude=float(latitude),
            longitude=float(longitude),
            altitude=float(altitude),
            position_covariance=cov,
            position_covariance_type=2 if covariance is not None else 0,
        )
        self.write_message(topic, "sensor_msgs/msg/NavSatFix", stamp, msg)

    def odometry(
        self,
        sensor: str,
        stamp: float,
        position: Any,
        quaternion_xyzw: Any,
        frame_id: str = "odom",
        child_frame_id: str = "base_link",
        role: str = "odometry",
        *,
        linear_velocity: Any = (0.0, 0.0, 0.0),
        angular_velocity: Any = (0.0, 0.0, 0.0),
    ) -> None:
        """A nav_msgs/Odometry (pose in frame_id, twist in child_frame_id)."""
        t = self._types
        topic = self.topics.topic(sensor, role)
        pose = t["geometry_msgs/msg/Pose"](position=_point(t, position), orientation=_quat(t, quaternion_xyzw))
        twist = t["geometry_msgs/msg/Twist"](linear=_vec(t, linear_velocity), angular=_vec(t, angular_velocity))
        msg = t["nav_msgs/msg/Odometry"](
            header=self._header(topic, stamp, frame_id),
            child_frame_id=child_frame_id,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
        )
        self.write_message(topic, "nav_msgs/msg/Odometry", stamp, msg)

    def image(
        self,
        sensor: str,
        role: str,
        stamp: float,
        array: np.ndarray,
        encoding: str,
        frame_id: str | None = None,
    ) -> None:
        """A sensor_msgs/Image from an HxW or HxWxC array (mono8, mono16, 16UC1, 32FC1, rgb8, bgr8, ...)."""
        if array.ndim not in (2, 3):
            raise ValueError(f"image must be HxW or HxWxC, got shape {array.shape}")
        arr = np.ascontiguousarray(array)
        if arr.dtype.byteorder == ">":
            arr = arr.astype(arr.dtype.newbyteorder("<"))
        topic = self.topics.topic(sensor, role)
        h, w = arr.shape[:2]
        msg = self._types["sensor_msgs/msg/Image"](
            header=self._header(topic, stamp, self._frame(sensor, frame_id)),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=arr.strides[0],
            data=arr.reshape(-1).view(np.uint8),
        )
        self.write_message(topic, "sensor_msgs/msg/Image", stamp, msg)


def _to_livox(points: np.ndarray) -> np.ndarray:
    if points.dtype.names is None or not {"x", "y", "z", "offset_time"} <= set(points.dtype.names):
        raise TypeError("livox points need a structured array with offset_time, x, y, z (LIVOX_POINT_DTYPE)")
    out = np.zeros(points.size, LIVOX_POINT_DTYPE)
    for name in LIVOX_POINT_DTYPE.names:
        if name in points.dtype.names:
            out[name] = points[name]
    return out


def _livox_points_bytes(points: np.ndarray, fmt: Format) -> bytes | memoryview:
    packed = np.ascontiguousarray(points)
    if fmt == "ros1" or packed.size == 0:
        return memoryview(packed.view(np.uint8).reshape(-1))
    padded = np.zeros((packed.size, _LIVOX_CDR_STRIDE), np.uint8)
    padded[:, : LIVOX_POINT_DTYPE.itemsize] = packed.view(np.uint8).reshape(packed.size, -1)
    # No padding after the last point: CDR pads before a member, not at the end of the message.
    return padded.tobytes()[: -(_LIVOX_CDR_STRIDE - LIVOX_POINT_DTYPE.itemsize)]
