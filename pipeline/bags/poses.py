"""Trajectories from pose topics of any ROS1 / ROS2 bag, read as evo 1.38.1 reads them.

A topic spec is a topic name holding geometry_msgs/PoseStamped, PoseWithCovarianceStamped,
TransformStamped or nav_msgs/Odometry, or ``TOPIC:PARENT.CHILD`` for the transform PARENT -> CHILD
published on a tf2_msgs/TFMessage topic (``/tf:map.base_link``, evo's spelling). Stamps are the
messages' header stamps, ``sec + nanosec * 1e-9`` as evo computes them; quaternions are checked
like a file's (pipeline.trajectory.validate).

A tf spec takes the PARENT -> CHILD transforms exactly as published, each at its own stamp; evo
instead looks the chain up in a tf2 buffer at a fixed rate (which needs ROS's tf2 installed). Chains
of several transforms are not composed here: publish or record the direct transform.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.bags.backend import Backend
from lidarbench.pipeline.bags.infer import normalise_msgtype
from lidarbench.pipeline.bags.typestore import build_typestore
from lidarbench.pipeline.diagnostics import Finding, InputError, Severity
from lidarbench.pipeline.errors import BagError
from lidarbench.pipeline.trajectory import validate
from lidarbench.pipeline.trajectory.core import Trajectory

POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
    "nav_msgs/msg/Odometry",
)
TF_TYPE = "tf2_msgs/msg/TFMessage"
# rosbags' ROS1 store lacks tf2_msgs; a bag that does not embed the definition still decodes with it
TF_DEFINITION = "geometry_msgs/TransformStamped[] transforms"


class PoseTopicError(BagError):
    """A bag topic that does not exist or holds no poses; the message lists the ones that do."""


@dataclass(frozen=True)
class PoseTopic:
    spec: str  # what to pass as --ref-topic / --est-topic
    msgtype: str
    count: int


class _PoseBag:
    def __init__(self, path: Path) -> None:
        self.backend = Backend(path)
        conns = self.backend.connections
        embedded = [
            (normalise_msgtype(c.msgtype), c.msgdef.data, "idl" if c.msgdef.format.name == "IDL" else "msg")
            for c in conns
            if c.msgdef is not None and c.msgdef.data
        ]
        self.store = build_typestore(self.backend.fmt, embedded, bundled=False)
        if TF_TYPE not in self.store.fielddefs:
            from rosbags.typesys import get_types_from_msg

            self.store.register(get_types_from_msg(TF_DEFINITION, TF_TYPE))
        self.by_topic: dict[str, list[Any]] = {}
        for c in conns:
            self.by_topic.setdefault(c.topic, []).append(c)

    def msgtype(self, topic: str) -> str:
        return normalise_msgtype(self.by_topic[topic][0].msgtype)

    def messages(self, topic: str) -> Any:
        for conn, _, raw in self.backend.messages(self.by_topic[topic], None, None):
            msgtype = normalise_msgtype(conn.msgtype)
            if self.backend.fmt == "ros1":
                yield self.store.deserialize_ros1(bytes(raw), msgtype)
            else:
                yield self.store.deserialize_cdr(bytes(raw), msgtype)

    def count(self, topic: str) -> int:
        return sum(int(getattr(c, "msgcount", 0) or 0) for c in self.by_topic[topic])

    def topics(self, scan_tf: bool = True) -> list[PoseTopic]:
        out = []
        for topic in sorted(self.by_topic):
            msgtype = self.msgtype(topic)
            n = self.count(topic)
            if msgtype in POSE_TYPES and n > 0:
                out.append(PoseTopic(topic, msgtype, n))
            elif msgtype == TF_TYPE and n > 0 and scan_tf:
                pairs: dict[tuple[str, str], int] = {}
                for msg in self.messages(topic):
                    for tf in msg.transforms:
                        key = (_frame(tf.header.frame_id), _frame(tf.child_frame_id))
                        pairs[key] = pairs.get(key, 0) + 1
                out += [PoseTopic(f"{topic}:{p}.{c}", TF_TYPE, k) for (p, c), k in sorted(pairs.items())]
        return out

    def close(self) -> None:
        self.backend.close()


def _frame(frame_id: str) -> str:
    return frame_id.lstrip("/")


def pose_topics(path: str | Path) -> list[PoseTopic]:
    """Every topic spec of the bag that holds poses (tf transforms as TOPIC:PARENT.CHILD)."""
    bag = _PoseBag(Path(path))
    try:
        return bag.topics()
    finally:
        bag.close()


@dataclass(frozen=True)
class StampedTransform:
    """One transform of a tf topic: `matrix` (4x4) maps `child` coordinates into `parent`'s."""

    stamp: float
    parent: str
    child: str
    matrix: np.ndarray
    static: bool  # published on a /tf_static topic


def read_transforms(path: str | Path) -> list[StampedTransform]:
    """Every transform on the bag's tf2_msgs/TFMessage topics (/tf, /tf_static and namespaced ones), in
    bag order; frame names without a leading slash."""
    from scipy.spatial.transform import Rotation

    bag = _PoseBag(Path(path))
    out = []
    try:
        for topic in sorted(bag.by_topic):
            if bag.msgtype(topic) != TF_TYPE:
                continue
            static = topic.rstrip("/").endswith("tf_static")
            for msg in bag.messages(topic):
                for tf in msg.transforms:
                    p, q, t = tf.transform.translation, tf.transform.rotation, tf.header.stamp
                    m = np.eye(4)
                    norm = float(np.linalg.norm([q.x, q.y, q.z, q.w]))
                    if norm > 1e-9:
                        m[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
                    m[:3, 3] = [p.x, p.y, p.z]
                    out.append(StampedTransform(t.sec + t.nanosec * 1e-9, _frame(tf.header.frame_id),
                                                _frame(tf.child_frame_id), m, static))
    finally:
        bag.close()
    return out


def read_pose_topic(path: str | Path, spec: str) -> tuple[Trajectory, list[Finding]]:
    """The trajectory on topic ``spec`` of the bag at ``path`` and the findings about it.

    Raises PoseTopicError (naming the topic and listing those that hold poses) for a topic that is
    missing, of another type or empty, and InputError for poses that cannot be scored."""
    path = Path(path)
    bag = _PoseBag(path)
    try:
        return _read(bag, path, spec)
    finally:
        bag.close()


def _read(bag: _PoseBag, path: Path, spec: str) -> tuple[Trajectory, list[Finding]]:
    topic, tf_pair = spec, None
    if spec not in bag.by_topic and ":" in spec:
        topic, _, frames = spec.partition(":")
        parent, dot, child = frames.partition(".")
        if not dot or not parent or not child:
            raise _topic_error(bag, path, spec, "is not TOPIC:PARENT.CHILD (e.g. /tf:map.base_link)")
        tf_pair = (_frame(parent), _frame(child))
    if topic not in bag.by_topic:
        raise _topic_error(bag, path, spec, "is not in the bag")
    msgtype = bag.msgtype(topic)
    if tf_pair is None and msgtype not in POSE_TYPES:
        hint = f" (a tf topic: use {topic}:PARENT.CHILD)" if msgtype == TF_TYPE else ""
        raise _topic_error(bag, path, spec, f"holds {msgtype}, not poses{hint}")
    if tf_pair is not None and msgtype != TF_TYPE:
        raise _topic_error(bag, path, spec, f"holds {msgtype}, not {TF_TYPE}")
    rows = _tf_rows(bag, topic, tf_pair) if tf_pair else _pose_rows(bag, topic, msgtype)
    if not rows:
        raise _topic_error(bag, path, spec, "holds no poses")
    values = np.asarray(rows, dtype=np.float64)
    return _trajectory(values, f"{path}:{spec}")


def _pose_rows(bag: _PoseBag, topic: str, msgtype: str) -> list[tuple[float, ...]]:
    rows = []
    for msg in bag.messages(topic):
        t = msg.header.stamp
        if msgtype.endswith("TransformStamped"):
            p, q = msg.transform.translation, msg.transform.rotation
        else:
            pose = msg.pose
            while not hasattr(pose, "position"):  # PoseWithCovariance (also inside Odometry)
                pose = pose.pose
            p, q = pose.position, pose.orientation
        rows.append((t.sec + t.nanosec * 1e-9, p.x, p.y, p.z, q.x, q.y, q.z, q.w))
    return rows


def _tf_rows(bag: _PoseBag, topic: str, pair: tuple[str, str]) -> list[tuple[float, ...]]:
    rows = []
    for msg in bag.messages(topic):
        for tf in msg.transforms:
            if (_frame(tf.header.frame_id), _frame(tf.child_frame_id)) != pair:
                continue
            t, p, q = tf.header.stamp, tf.transform.translation, tf.transform.rotation
            rows.append((t.sec + t.nanosec * 1e-9, p.x, p.y, p.z, q.x, q.y, q.z, q.w))
    return rows


def _trajectory(values: np.ndarray, name: str) -> tuple[Trajectory, list[Finding]]:
    findings: list[Finding] = []

    def line_of(row: int) -> int:
        return int(row) + 1  # "line" = message number on the topic

    stamps = values[:, 0]
    if not np.isfinite(values).all():
        bad = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
        raise InputError.single(f"message {bad + 1} has a NaN or infinite value", name, bad + 1)
    validate.check_count(len(values), 2, name, findings)
    repeats = validate.check_stamps(stamps, line_of, name, findings)
    if any(f.severity is Severity.ERROR for f in findings):
        raise InputError(findings)
    quats, usable = validate.check_quaternions(values[:, 4:8], line_of, name, findings)
    validate.report_duplicates(repeats, stamps, "keep", line_of, name, findings)
    traj = Trajectory(
        np.ascontiguousarray(stamps),
        np.ascontiguousarray(values[:, 1:4]),
        np.ascontiguousarray(quats),
        usable,
        True,
        {"source": name, "format": "bag", "time_unit": "s"},
    )
    return traj, findings


def _topic_error(bag: _PoseBag, path: Path, spec: str, problem: str) -> PoseTopicError:
    topics = bag.topics()
    listing = ", ".join(f"{t.spec} ({t.msgtype.split('/')[-1]}, {t.count})" for t in topics) or "none"
    return PoseTopicError(f"{path}: topic {spec!r} {problem}; topics with poses: {listing}")
