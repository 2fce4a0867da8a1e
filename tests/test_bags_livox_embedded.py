"""livox_ros_driver/CustomMsg decoded from the definition the bag itself carries."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.bags.layouts import LIVOX_POINT_DTYPE
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.bags.writer import BagWriter
from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Reader as Reader2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

LIVOX = "livox_ros_driver/msg/CustomMsg"


def livox_points(n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = np.zeros(n, LIVOX_POINT_DTYPE)
    p["offset_time"] = np.sort(rng.integers(0, 100_000_000, n)).astype(np.uint32)
    p["x"], p["y"], p["z"] = rng.normal(size=(3, n)).astype(np.float32)
    p["reflectivity"] = rng.integers(0, 255, n)
    p["tag"] = rng.integers(0, 48, n)
    p["line"] = rng.integers(0, 6, n)
    return p


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_reader_with_only_the_embedded_definition(tmp_path, fmt):
    pts = livox_points(2400)
    path = tmp_path / ("avia.bag" if fmt == "ros1" else "avia")
    with BagWriter(path, fmt=fmt) as w:
        for k in range(3):
            w.livox("Hori", 10.0 + 0.1 * k, pts[k * 800 : (k + 1) * 800], "hori_frame", lidar_id=k)

    fresh = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    assert LIVOX not in fresh.fielddefs  # the reader below cannot know the type from anywhere else

    with open_bag(path, bundled_msgs=False) as bag:
        assert LIVOX in bag.typestore.fielddefs
        frames = list(bag.frames(["Horizon"]))
    assert [f.index for f in frames] == [0, 1, 2]
    for k, f in enumerate(frames):
        assert f.raw.tobytes() == pts[k * 800 : (k + 1) * 800].tobytes()
        assert f.frame_id == "hori_frame" and abs(f.stamp - (10.0 + 0.1 * k)) < 1e-9


def test_third_party_reader_decodes_our_custommsg_from_its_embedded_definition(tmp_path):
    pts = livox_points(50)
    path = tmp_path / "avia.bag"
    with BagWriter(path) as w:
        w.livox("Avia", 3.0, pts, "avia_frame", timebase_ns=3_000_000_000)
    store = get_typestore(Stores.ROS1_NOETIC)
    with Reader1(path) as reader:
        ((conn, _, raw),) = list(reader.messages())
        store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        msg = store.deserialize_ros1(raw, conn.msgtype)
    assert conn.digest == "e4d6829bdfe657cb6c21a746c86b21a6"  # md5 of the livox_ros_driver definition
    assert msg.point_num == 50 and msg.timebase == 3_000_000_000
    assert [p.line for p in msg.points] == pts["line"].tolist()
    np.testing.assert_array_equal([p.x for p in msg.points], pts["x"])


def test_ros2_bag_carries_the_definition(tmp_path):
    path = tmp_path / "avia"
    with BagWriter(path, fmt="ros2") as w:
        w.livox("Avia", 3.0, livox_points(5), "avia_frame")
    with Reader2(path) as reader:
        (conn,) = reader.connections
    assert "CustomPoint[] points" in conn.msgdef.data and "uint8 line" in conn.msgdef.data


def test_a_different_driver_definition_in_the_bag_wins_over_the_bundled_one(tmp_path):
    """A CustomPoint with an extra member: decoding it with the bundled layout would misread every point,
    so correct values prove the reader used the bag's own definition."""
    custom_point = (
        "uint32 offset_time\nfloat32 x\nfloat32 y\nfloat32 z\nuint8 reflectivity\nuint8 tag\nuint8 line\n"
        "float64 extra\n"
    )
    custom_msg = (
        "std_msgs/Header header\nuint64 timebase\nuint32 point_num\nuint8 lidar_id\nuint8[3] rsvd\n"
        "CustomPoint[] points\n"
    )
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(custom_point, "livox_ros_driver/msg/CustomPoint"))
    store.register(get_types_from_msg(custom_msg, LIVOX))
    t = store.types
    pts = livox_points(20)
    points = [
        t["livox_ros_driver/msg/CustomPoint"](
            offset_time=int(p["offset_time"]),
            x=float(p["x"]),
            y=float(p["y"]),
            z=float(p["z"]),
            reflectivity=int(p["reflectivity"]),
            tag=int(p["tag"]),
            line=int(p["line"]),
            extra=1e300,
        )
        for p in pts
    ]
    header = t["std_msgs/msg/Header"](
        seq=0, stamp=t["builtin_interfaces/msg/Time"](sec=7, nanosec=0), frame_id="avia_frame"
    )
    msg = t[LIVOX](
        header=header, timebase=7_000_000_000, point_num=20, lidar_id=1, rsvd=np.zeros(3, np.uint8), points=points
    )
    path = tmp_path / "variant.bag"
    with Writer1(path) as w:
        conn = w.add_connection("/avia/livox/lidar", LIVOX, typestore=store)
        w.write(conn, 7_000_000_000, store.serialize_ros1(msg, LIVOX))

    with open_bag(path) as bag:
        f = bag.frame("Avia", 0)
    for name in LIVOX_POINT_DTYPE.names:
        np.testing.assert_array_equal(f.raw[name], pts[name])
    np.testing.assert_array_equal(f.points["ring"], pts["line"])
