"""Which TIERS sensor a topic is: by the release's topic names, else inferred from the message type,
the point layout of a sample message, frame ids and topic namespaces."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.bags.topics import TopicMap
from lidarbench.pipeline.manifest import Manifest, Release

POINTS = "sensor_msgs/msg/PointCloud2"
LIVOX = "livox_ros_driver/msg/CustomMsg"
IMU = "sensor_msgs/msg/Imu"
IMAGE = "sensor_msgs/msg/Image"
POSE = "geometry_msgs/msg/PoseStamped"
FIX = "sensor_msgs/msg/NavSatFix"
ODOM = "nav_msgs/msg/Odometry"

# Tokens in topic names / frame ids that name a TIERS sensor.
_HINTS: tuple[tuple[str, str], ...] = (
    ("os0", "OS0-128"),
    ("os1", "OS1-64"),
    ("velodyne", "VLP-16"),
    ("velo", "VLP-16"),
    ("vlp", "VLP-16"),
    ("avia", "Avia"),
    ("horizon", "Horizon"),
    ("hori", "Horizon"),
    ("l515", "L515"),
    ("t265", "T265"),
    ("mocap", "MOCAP"),
    ("vrpn", "MOCAP"),
    ("optitrack", "MOCAP"),
    ("mavros", "GNSS"),
    ("gps", "GNSS"),
    ("gnss", "GNSS"),
)
_IMAGE_ROLES = (
    ("range", "range_image"),
    ("reflec", "reflectivity_image"),
    ("nearir", "nearir_image"),
    ("ambient", "nearir_image"),
    ("signal", "signal_image"),
    ("fisheye1", "fisheye1_image"),
    ("fisheye2", "fisheye2_image"),
    ("depth", "depth_image"),
    ("color", "color_image"),
    ("rgb", "color_image"),
)


@dataclass(frozen=True)
class Assignment:
    topic: str
    msgtype: str
    sensor: str | None  # None: not a TIERS stream we recognise
    role: str | None
    inferred: bool  # False when the release's topic map named it
    by_type: bool = False  # True when only the message type named the sensor (PoseStamped -> MOCAP, ...)


def normalise_msgtype(msgtype: str) -> str:
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else msgtype


def detect_release(topics: set[str], manifest: Manifest) -> Release | None:
    """The release whose own topic names (not shared with the other release) the bag uses most."""
    sets = {r: {t.topic for t in manifest.topics_for(r)} for r in manifest.topics}
    scores = {r: len(topics & (s - set().union(*(o for k, o in sets.items() if k != r)))) for r, s in sets.items()}
    best = max(scores, key=lambda r: scores[r])
    if scores[best] > 0:
        return best
    if any(topics & s for s in sets.values()):
        return "enhanced"  # only names both releases share: read with the current map
    return None


def _hint(text: str) -> str | None:
    """The TIERS sensor a name's whole word names: `velo` in `/velo/points`, not in
    `/velocity_controller/odom` (a word ends at a non-letter; digits may follow, as in vlp16)."""
    low = text.lower()
    for token, sensor in _HINTS:
        if re.search(rf"(^|[^a-z]){token}([^a-z]|$)", low):
            return sensor
    return None


def _namespace(topic: str) -> str:
    return topic.rsplit("/", 1)[0]


def lidar_from_cloud(raw: np.ndarray, height: int, frame_id: str, topic: str) -> str | None:
    """OS0-128 / OS1-64 / VLP-16 / L515 from a sample cloud's layout, ring count and names."""
    names = set(raw.dtype.names or ())
    if {"rgb", "rgba"} & names and "ring" not in names:
        return "L515"
    hinted = _hint(frame_id) or _hint(topic)
    rings = height if height > 1 else None
    if rings is None and "ring" in names and raw.size:
        rings = int(np.unique(raw["ring"]).size)
    ouster_like = {"t", "reflectivity", "ring"} <= names or "ambient" in names
    if ouster_like:
        if rings is not None and rings > 64 or hinted == "OS0-128":
            return "OS0-128"
        return "OS1-64"
    if "ring" in names and (rings is not None and rings <= 16 or hinted == "VLP-16"):
        return "VLP-16"
    if rings in (128,):
        return "OS0-128"
    if rings in (64,):
        return "OS1-64"
    return hinted if hinted in ("OS0-128", "OS1-64", "VLP-16", "L515") else None


def assign_topics(
    connections: list[tuple[str, str]],
    release: Release | None,
    manifest: Manifest,
    sample_cloud: Callable[[str], tuple[np.ndarray, int, str]],
    sample_frame_id: Callable[[str], str],
    sample_livox_xyz: Callable[[str], np.ndarray | None],
    overrides: dict[str, tuple[str, str]] | None = None,
) -> list[Assignment]:
    """Assign every (topic, msgtype) to a (sensor, role). `sample_cloud(topic)` returns the raw structured
    array, height and frame id of the topic's first message, `sample_frame_id(topic)` its frame id and
    `sample_livox_xyz(topic)` the (N, 3) points of a livox topic's first frame (None if undecodable)."""
    overrides = overrides or {}
    tmap = TopicMap.from_manifest(release, manifest) if release else None
    out: dict[str, Assignment] = {}
    taken: set[tuple[str, str]] = set()

    def put(topic: str, msgtype: str, sensor: str | None, role: str | None, inferred: bool,
            by_type: bool = False) -> None:
        if sensor and role and (sensor, role) in taken:
            sensor, role = None, None  # a second stream for the same slot stays unmapped, not overwritten
        if sensor and role:
            taken.add((sensor, role))
        out[topic] = Assignment(topic, msgtype, sensor, role, inferred, by_type and bool(sensor and role))

    pending = []
    for topic, msgtype in connections:
        msgtype = normalise_msgtype(msgtype)
        if topic in overrides:
            put(topic, msgtype, *overrides[topic], inferred=False)
        elif tmap and (entry := tmap.entry(topic)):
            put(topic, msgtype, entry.sensor, entry.role, inferred=False)
        else:
            pending.append((topic, msgtype))

    lidar_ns: dict[str, str] = {}
    livox_hints = {t: _hint(sample_frame_id(t)) or _hint(t) for t, m in pending if is_livox(m)}
    # Lidars first (their namespaces identify IMUs and images); named livox units before unnamed ones.
    lidars = [(t, m) for t, m in pending if m == POINTS or is_livox(m)]
    lidars.sort(key=lambda tm: is_livox(tm[1]) and livox_hints[tm[0]] not in ("Avia", "Horizon"))
    for topic, msgtype in lidars:
        if msgtype == POINTS:
            raw, height, frame_id = sample_cloud(topic)
            sensor = lidar_from_cloud(raw, height, frame_id, topic)
        else:
            sensor = livox_hints[topic]
            if sensor not in ("Avia", "Horizon"):
                sensor = _livox_by_fov(sample_livox_xyz(topic), taken)
        if sensor:
            lidar_ns[_namespace(topic)] = sensor
        put(topic, msgtype, sensor, "points" if sensor else None, inferred=True)

    for topic, msgtype in pending:
        if msgtype == POINTS or is_livox(msgtype):
            continue
        named = lidar_ns.get(_namespace(topic)) or _hint(sample_frame_id(topic)) or _hint(topic)
        sensor = named or TYPE_SENSORS.get(msgtype)
        role = _role(topic, msgtype, sensor)
        put(topic, msgtype, sensor if role else None, role if sensor else None, inferred=True, by_type=named is None)
    return [out[t] for t, _ in connections]


# The TIERS stream a topic is taken for when nothing but its message type says what it is.
TYPE_SENSORS = {POSE: "MOCAP", FIX: "GNSS"}
PLATFORM_TYPES = (ODOM, POSE)  # pose streams a platform can follow, in order of preference


def is_tiers_stream(sensor: str | None, role: str | None, by_type: bool) -> bool:
    """Whether a stream is a TIERS sensor's: named by the release's topic map, a topic/frame/namespace
    hint, or the lidar it sits beside, not only by its message type (a generic bag's PoseStamped is
    some robot's pose, not the TIERS MOCAP)."""
    return bool(sensor and role) and not by_type


def stream_label(topic: str, msgtype: str) -> str:
    """What a stream that is no TIERS sensor's is called in a UI: its topic and message type."""
    return f"{topic} ({msgtype.rsplit('/', 1)[-1]})"


def platform_stream(streams: list[tuple[str, str, int, bool]]) -> str | None:
    """The topic a platform follows when there is no ground truth, from (topic, msgtype, count,
    tiers) of the bag's streams: a TIERS MOCAP/odometry stream first, then Odometry before
    PoseStamped (odometry is the robot's own body frame), then the longest stream; None without one."""
    usable = [s for s in streams if normalise_msgtype(s[1]) in PLATFORM_TYPES and s[2] >= 2]
    if not usable:
        return None
    best = min(usable, key=lambda s: (not s[3], PLATFORM_TYPES.index(normalise_msgtype(s[1])), -s[2], s[0]))
    return best[0]


def is_livox(msgtype: str) -> bool:
    return msgtype.startswith("livox") and msgtype.endswith("/CustomMsg")


def _livox_by_fov(xyz: np.ndarray | None, taken: set[tuple[str, str]]) -> str | None:
    """Avia (77.2 deg vertical field of view) or Horizon (25.1 deg) from a frame's elevation spread."""
    free = [s for s in ("Avia", "Horizon") if (s, "points") not in taken]
    if xyz is not None and len(xyz) >= 50:
        elevation = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
        lo, hi = np.percentile(elevation, [1, 99])
        guess = "Avia" if hi - lo > 40.0 else "Horizon"
        if guess in free:
            return guess
    return free[0] if free else None


def _role(topic: str, msgtype: str, sensor: str | None) -> str | None:
    low = topic.lower()
    if msgtype == IMU:
        if sensor in ("L515", "T265"):
            return "accel" if "accel" in low else "gyro" if "gyro" in low else None
        return "imu"
    if msgtype == IMAGE:
        return next((role for token, role in _IMAGE_ROLES if token in low), None)
    if msgtype == POSE:
        return "pose"
    if msgtype == FIX:
        return "raw_fix" if "raw" in low else "fix"
    if msgtype == ODOM:
        return "local_odometry" if "global_position" in low else "odometry"
    return None
