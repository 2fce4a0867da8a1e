"""Each PointCloud2 layout written by BagWriter is byte-compatible with the real driver's: field names,
offsets, PointField datatypes and point_step as the drivers publish them, checked in the written bag
with rosbags' own deserialiser."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.bags.layouts import (
    FLOAT32,
    L515_DTYPE,
    LIVOX_POINT_DTYPE,
    OUSTER_DTYPE,
    UINT8,
    UINT16,
    UINT32,
    VELODYNE_DTYPE,
    VELODYNE_LEGACY_DTYPE,
    dtype_from_pointfields,
    pointfields,
)
from lidarbench.pipeline.bags.writer import BagWriter
from rosbags.rosbag1 import Reader
from rosbags.typesys import Stores, get_typestore

# (name, offset, datatype) and point_step as published by the drivers (ouster_example ROS1,
# velodyne_pointcloud XYZIRT / PointXYZIR, realsense2_camera pointcloud filter).
DRIVER_LAYOUTS = {
    "ouster": (
        OUSTER_DTYPE,
        [
            ("x", 0, FLOAT32),
            ("y", 4, FLOAT32),
            ("z", 8, FLOAT32),
            ("intensity", 16, FLOAT32),
            ("t", 20, UINT32),
            ("reflectivity", 24, UINT16),
            ("ring", 26, UINT8),
            ("ambient", 28, UINT16),
            ("range", 32, UINT32),
        ],
        48,
    ),
    "velodyne": (
        VELODYNE_DTYPE,
        [
            ("x", 0, FLOAT32),
            ("y", 4, FLOAT32),
            ("z", 8, FLOAT32),
            ("intensity", 12, FLOAT32),
            ("ring", 16, UINT16),
            ("time", 18, FLOAT32),
        ],
        22,
    ),
    "velodyne_legacy": (
        VELODYNE_LEGACY_DTYPE,
        [("x", 0, FLOAT32), ("y", 4, FLOAT32), ("z", 8, FLOAT32), ("intensity", 16, FLOAT32), ("ring", 20, UINT16)],
        32,
    ),
    "l515": (L515_DTYPE, [("x", 0, FLOAT32), ("y", 4, FLOAT32), ("z", 8, FLOAT32), ("rgb", 16, FLOAT32)], 20),
}
SENSOR_OF = {"ouster": "OS0", "velodyne": "Velo", "velodyne_legacy": "Velo", "l515": "L515"}


@pytest.mark.parametrize("name", sorted(DRIVER_LAYOUTS))
def test_written_pointcloud2_matches_driver_layout(tmp_path, name):
    dtype, expected, step = DRIVER_LAYOUTS[name]
    rng = np.random.default_rng(1)
    pts = np.zeros(64, dtype)
    for field in dtype.names:
        pts[field] = rng.integers(0, 200, pts.size)
    path = tmp_path / "layout.bag"
    with BagWriter(path) as w:
        w.pointcloud2(SENSOR_OF[name], 12.25, pts, "frame", height=4 if name == "ouster" else 1)

    store = get_typestore(Stores.ROS1_NOETIC)
    with Reader(path) as reader:
        ((conn, _, raw),) = list(reader.messages())
        msg = store.deserialize_ros1(raw, conn.msgtype)
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [(*e, 1) for e in expected]
    assert msg.point_step == step and msg.row_step == step * msg.width
    assert msg.height * msg.width == pts.size
    # The payload is exactly the driver struct bytes, padding included.
    assert bytes(msg.data) == pts.tobytes()


def test_livox_point_is_the_packed_ros1_custompoint():
    assert LIVOX_POINT_DTYPE.itemsize == 19
    assert [(f.name, f.offset, f.datatype) for f in pointfields(LIVOX_POINT_DTYPE)] == [
        ("offset_time", 0, UINT32),
        ("x", 4, FLOAT32),
        ("y", 8, FLOAT32),
        ("z", 12, FLOAT32),
        ("reflectivity", 16, UINT8),
        ("tag", 17, UINT8),
        ("line", 18, UINT8),
    ]


def test_dtype_from_pointfields_inverts_pointfields():
    for dtype, _, step in DRIVER_LAYOUTS.values():
        rebuilt = dtype_from_pointfields(pointfields(dtype), step)
        assert rebuilt == dtype


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_large_clouds_are_serialised_exactly_as_rosbags_would(tmp_path, fmt):
    """Clouds above the chunk size take the writer's no-copy path; rosbags' plain reader must read them
    back and the bytes must equal rosbags' own serialisation of the same message."""
    from lidarbench.pipeline.bags.typestore import build_typestore
    from rosbags.rosbag2 import Reader as Reader2

    big = np.zeros(2048 * 16, OUSTER_DTYPE)  # 1.5 MB > 1 MB chunk threshold
    big["x"] = np.arange(big.size)
    small = np.zeros(10, VELODYNE_DTYPE)
    path = tmp_path / ("big.bag" if fmt == "ros1" else "big")
    with BagWriter(path, fmt=fmt) as w:
        w.pointcloud2("Velo", 1.0, small, "velodyne")
        w.pointcloud2("OS0", 1.05, big, "os0_sensor", height=16)
        w.imu("OS0", 1.07, [0, 0, 0], [0, 0, 9.8])
        w.pointcloud2("OS0", 1.15, big, "os0_sensor", height=16)
        w.pointcloud2("Velo", 1.2, small, "velodyne")

    store = build_typestore(fmt)
    with Reader(path) if fmt == "ros1" else Reader2(path) as reader:
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    assert [(topic, t) for topic, t, _ in got] == [
        ("/velodyne_points", 1_000_000_000),
        ("/os0_cloud_node/points", 1_050_000_000),
        ("/os0_cloud_node/imu", 1_070_000_000),
        ("/os0_cloud_node/points", 1_150_000_000),
        ("/velodyne_points", 1_200_000_000),
    ]
    deser = store.deserialize_ros1 if fmt == "ros1" else store.deserialize_cdr
    ser = store.serialize_ros1 if fmt == "ros1" else store.serialize_cdr
    for topic, _, data in got:
        msgtype = "sensor_msgs/msg/Imu" if topic.endswith("imu") else "sensor_msgs/msg/PointCloud2"
        assert bytes(ser(deser(data, msgtype), msgtype)) == data
    cloud = deser(got[1][2], "sensor_msgs/msg/PointCloud2")
    assert bytes(cloud.data) == big.tobytes() and cloud.height == 16
