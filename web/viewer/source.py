"""One open bag for one viewer tab: frame stamps per (layer, role), nearest frames, IMU series,
pose paths.

Wraps pipeline.bags.open_bag. Any ROS1/ROS2 bag works: a stream the reader recognises as a TIERS
sensor is named by its manifest key (OS0, Velo, ...; MOCAP and GNSS for the ground-truth streams),
every other PointCloud2 / Livox / Imu / Image / PoseStamped / Odometry / NavSatFix topic is a
layer named by its topic and type, with the role its message type gives (which stream is a TIERS
one, what the platform follows and how frames link are pipeline.bags' rules: infer.py, tf.py)."""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.bags.frames import ImuSeries
from lidarbench.pipeline.manifest import Manifest

__all__ = ["IMAGE_ROLES", "ImuSeries", "RawCloud", "SequenceSource", "image_to_rgb"]

IMAGE_ROLES = ("range_image", "reflectivity_image", "color_image", "fisheye1_image")
PATH_ROLES = ("pose", "odometry", "local_odometry", "fix")
# The role a topic that is no TIERS stream gets from its message type.
TYPE_ROLES = {
    "sensor_msgs/msg/PointCloud2": "points", "sensor_msgs/msg/Imu": "imu", "sensor_msgs/msg/Image": "image",
    "geometry_msgs/msg/PoseStamped": "pose", "nav_msgs/msg/Odometry": "odometry", "sensor_msgs/msg/NavSatFix": "fix",
}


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
        self._names: dict[str, str] = {}  # layer key -> what the reader is asked for (name or topic)
        self._roles: dict[str, list[str]] = {}  # layer key -> its roles
        self._topic_layers: set[str] = set()
        self._topics: dict[str, list[str]] = {}  # layer key -> its topics
        self._msgtypes: dict[str, str] = {}  # topic -> message type
        self._counts: dict[str, int] = {}  # topic -> messages
        self._links: Any = None  # pipeline.bags.tf.FrameLinks of the cloud topics, read on first use
        for info in self._bag.streams():
            self._add_layer(info)
        self.start = float(self._bag.start)
        self.end = float(self._bag.end)

    def _add_layer(self, info: Any) -> None:
        from lidarbench.pipeline.bags.infer import is_livox, is_tiers_stream

        self._msgtypes[info.topic] = info.msgtype
        self._counts[info.topic] = int(info.count or 0)
        if is_tiers_stream(info.sensor, info.role, getattr(info, "by_type", False)):
            try:
                key = self._manifest.sensor(info.sensor).key
            except KeyError:
                key = info.sensor  # MOCAP, GNSS
            self._names[key] = info.sensor
            self._roles.setdefault(key, []).append(info.role)
            self._topics.setdefault(key, []).append(info.topic)
            return
        role = "points" if is_livox(info.msgtype) else TYPE_ROLES.get(info.msgtype)
        if role is None or not info.count:
            return
        self._names[info.topic] = info.topic
        self._roles[info.topic] = [role]
        self._topics[info.topic] = [info.topic]
        self._topic_layers.add(info.topic)

    def is_topic_layer(self, key: str) -> bool:
        """True for a layer that is a bag topic, not a TIERS sensor (a generic bag's)."""
        return key in self._topic_layers

    def close(self) -> None:
        self._stack.close()

    @property
    def sensors(self) -> list[str]:
        """Keys of the layers in the bag: TIERS sensors in manifest order, then topics."""
        order = [s.key for s in self._manifest.sensors] + ["MOCAP", "GNSS"]
        return sorted(self._names, key=lambda k: (order.index(k) if k in order else len(order), k))

    def label(self, key: str) -> str:
        """A layer's display name: the sensor key with the model where it says more ("OS0 · OS0-128"),
        or the topic of a layer that is no TIERS sensor."""
        if key in self._topic_layers:
            from lidarbench.pipeline.bags.infer import stream_label

            return stream_label(key, self._msgtypes.get(key, ""))
        try:
            name = self._manifest.sensor(key).name
        except KeyError:  # MOCAP / GNSS: any pose or fix topic is taken for them; say which
            return f"{key} · {', '.join(self._topics.get(key, []))}"
        return key if name.lower() == key.lower() else f"{key} · {name}"

    def imu_keys(self) -> list[str]:
        return [k for k in self.sensors if self.has(k, "imu")]

    def lidars(self) -> list[str]:
        """Layers with point clouds: the TIERS lidars, and every other cloud topic."""
        return [k for k in self.sensors if self.has(k, "points") and (k in self._topic_layers or self._is_lidar(k))]

    def _is_lidar(self, key: str) -> bool:
        try:
            return self._manifest.sensor(key).is_lidar
        except KeyError:
            return False

    def platform_topic(self) -> str | None:
        """The pose stream (PoseStamped / Odometry topic) the platform follows when the sequence has no
        ground truth (pipeline.bags.infer.platform_stream), or None."""
        from lidarbench.pipeline.bags.infer import platform_stream

        streams = [(topic, msgtype, self._counts.get(topic, 0), topic not in self._topic_layers)
                   for key in self.sensors for topic in self._topics.get(key, [])
                   if (msgtype := self._msgtypes.get(topic, ""))]
        return platform_stream(streams)

    def platform_track(self) -> tuple[str, Any] | None:
        """(topic, Trajectory) of platform_topic(), read with the one bag pose reader, or None."""
        from lidarbench.pipeline.bags.poses import read_pose_topic

        topic = self.platform_topic()
        if topic is None:
            return None
        return topic, read_pose_topic(self.path, topic)[0]

    def frame_links(self) -> Any:
        """How the cloud topics that are no TIERS sensors' link through the bag's fixed tf transforms
        (pipeline.bags.tf.FrameLinks, keyed by frame id), read once."""
        if self._links is None:
            from lidarbench.pipeline.bags.poses import read_transforms
            from lidarbench.pipeline.bags.tf import FrameLinks, link_frames

            frames = [self.frame_id(k) for k in self.lidars() if k in self._topic_layers]
            has_tf = any(m.endswith("TFMessage") for m in self._msgtypes.values())
            self._links = link_frames(frames, read_transforms(self.path)) if frames and has_tf \
                else FrameLinks(None, {}, tuple(f for f in frames if f))
        return self._links

    def frame_id(self, key: str) -> str:
        """The frame id of a cloud layer's first message ("" when it has none)."""
        with self._lock:
            return self._bag.frame_id(self._names[key]).lstrip("/")

    def mount(self, key: str) -> np.ndarray | None:
        """4x4 cloud frame -> the topics' common frame (frame_links) of a topic layer, None when no fixed
        transform places it (then it is drawn in its own frame)."""
        if key not in self._topic_layers:
            return None
        return self.frame_links().to_root.get(self.frame_id(key))

    def paths(self) -> list[tuple[str, str]]:
        """(layer, role) of every pose stream: PoseStamped, Odometry, NavSatFix."""
        return [(k, r) for k in self.sensors for r in self._roles.get(k, []) if r in PATH_ROLES]

    def pose_path(self, key: str, role: str) -> tuple[np.ndarray, np.ndarray]:
        """(stamps (N,), positions (N, 3)) of a pose stream; NavSatFix in ENU metres about its first fix."""
        stamps, positions = [], []
        with self._lock:
            for frame in self._bag.frames([self._names[key]], roles=(role,)):
                if frame.role and frame.role != role and key not in self._topic_layers:
                    continue
                p = getattr(frame, "enu", None) if role == "fix" else getattr(frame, "position", None)
                if p is None:
                    continue
                stamps.append(float(frame.stamp))
                positions.append(np.asarray(p, dtype=np.float64)[:3])
        return np.array(stamps), np.array(positions).reshape(-1, 3)

    def has(self, key: str, role: str) -> bool:
        return role in self._roles.get(key, []) and len(self.stamps(key, role)) > 0

    def stamps(self, key: str, role: str = "points") -> np.ndarray:
        cache_key = (key, role)
        if cache_key not in self._stamps:
            name = self._names.get(key) if role in self._roles.get(key, []) else None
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
        """The lidar message nearest to t, decoded as little as possible (see RawCloud): a PointCloud2 in its
        driver's layout (TiersBag.driver_cloud_at), a Livox frame normalised."""
        name = self._names[key]
        with self._lock:
            raw = self._bag.driver_cloud_at(name, t)
            if raw is not None:
                return RawCloud(key, raw.stamp_ns * 1e-9, raw.stamp_ns, raw.points, normalised=False)
            frame = self._bag.frame_at(name, t, role="points")
        stamp = float(frame.stamp)
        return RawCloud(key, stamp, int(round(stamp * 1e9)), frame.points, normalised=True)

    def frame(self, key: str, t: float, role: str = "points") -> Any:
        """The frame nearest to t (a cloud frame with .stamp/.points, or an image frame)."""
        with self._lock:
            return self._bag.frame_at(self._names[key], t, role=role)

    def image_roles(self) -> list[tuple[str, str]]:
        """(layer, role) pairs with images in this bag (role "image" for an image topic)."""
        return [(k, r) for k in self.sensors for r in (*IMAGE_ROLES, "image") if self.has(k, r)]

    def imu(self, key: str) -> ImuSeries | None:
        """All IMU samples of a sensor in SI units (pipeline.bags.imu.read_imu, the series mapping and
        calibration use), or None when the bag has none."""
        from lidarbench.pipeline.bags.imu import ImuError, read_imu

        name = self._names.get(key)
        if name is None or not self.has(key, "imu"):
            return None
        with self._lock:
            try:
                return read_imu(self._bag, name)
            except ImuError:
                return None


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
