"""Random access by time, time-ordered iteration, compressed bags, and clear errors on damaged bags."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from lidarbench.pipeline.bags.layouts import LIVOX_POINT_DTYPE, OUSTER_DTYPE
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.bags.writer import BagWriter
from lidarbench.pipeline.diagnostics import InputError

OS0_TIMES = [100.0, 100.1, 100.2, 100.35, 100.4, 100.9]  # uneven on purpose
AVIA_TIMES = [100.05, 100.15, 100.25, 100.45]


def ouster(tag: int, n: int = 2048) -> np.ndarray:
    p = np.zeros(n, OUSTER_DTYPE)
    p["x"] = tag  # identifies the frame
    p["ring"] = np.arange(n) % 128
    return p


def livox(tag: int, n: int = 500) -> np.ndarray:
    p = np.zeros(n, LIVOX_POINT_DTYPE)
    p["x"] = tag
    return p


def write_sequence(path, fmt="ros1", **kw):
    if fmt == "mcap":
        fmt, kw = "ros2", {**kw, "storage": "mcap"}
    with BagWriter(path, fmt=fmt, **kw) as w:
        for i, t in enumerate(OS0_TIMES):
            w.pointcloud2("OS0", t, ouster(i), "os0_sensor", height=16)
            w.imu("OS0", t + 0.001, [0, 0, i], [0, 0, 9.8], None, "os0_imu")
        for i, t in enumerate(AVIA_TIMES):
            w.livox("Avia", t, livox(i), "avia_frame")


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "mcap"])
def test_frame_at_returns_the_nearest_frame(tmp_path, fmt):
    path = tmp_path / ("seq.bag" if fmt == "ros1" else "seq")
    write_sequence(path, fmt)
    with open_bag(path) as bag:
        np.testing.assert_allclose(bag.stamps("OS0"), OS0_TIMES, rtol=0, atol=1e-9)
        for t in [99.0, 100.04, 100.06, 100.27, 100.28, 100.62, 100.66, 250.0]:
            expect = int(np.argmin(np.abs(np.array(OS0_TIMES) - t)))
            f = bag.frame_at("OS0", t)
            assert f.index == expect and f.points["x"][0] == expect, t
        assert bag.frame_at("Avia", 100.3).points["x"][0] == 2
        assert bag.frame_at("OS0", 100.36, role="imu").angular_velocity[2] == 3
        assert bag.frame("OS0", -1).index == len(OS0_TIMES) - 1
        assert bag.start == pytest.approx(100.0) and bag.end == pytest.approx(100.901)


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "mcap"])
def test_frames_iterate_across_sensors_in_time_order(tmp_path, fmt):
    path = tmp_path / ("seq.bag" if fmt == "ros1" else "seq")
    write_sequence(path, fmt)
    with open_bag(path) as bag:
        frames = list(bag.frames(["OS0", "Avia"], roles=("points",)))
        assert [round(f.bag_time, 3) for f in frames] == sorted(OS0_TIMES + AVIA_TIMES)
        assert [f.points["x"][0] for f in frames if f.sensor == "Avia"] == [0, 1, 2, 3]
        assert [f.index for f in frames if f.sensor == "OS0-128"] == list(range(len(OS0_TIMES)))
        window = list(bag.frames(None, roles=("points", "imu"), start=100.15, stop=100.4))
        got = [(f.sensor, f.role, f.index) for f in window]
        assert got == [
            ("Avia", "points", 1),
            ("OS0-128", "points", 2),
            ("OS0-128", "imu", 2),
            ("Avia", "points", 2),
            ("OS0-128", "points", 3),
            ("OS0-128", "imu", 3),
        ]


def test_random_access_does_not_read_from_the_start(tmp_path):
    """Wreck the first chunk's bytes: late frames still come back, the early one fails with a clear error."""
    path = tmp_path / "seq.bag"
    write_sequence(path, chunk_threshold=1024)  # one chunk per message
    data = bytearray(path.read_bytes())
    first_cloud = data.find(b"os0_sensor")
    data[first_cloud : first_cloud + 20000] = b"\xff" * 20000
    path.write_bytes(bytes(data))
    with open_bag(path) as bag:
        assert bag.frame_at("OS0", 100.9).points["x"][0] == 5
        assert bag.frame_at("Avia", 100.45).points["x"][0] == 3
        with pytest.raises(InputError, match="seq.bag"):
            bag.frame_at("OS0", 100.0)


@pytest.mark.parametrize("compression", ["lz4", "bz2"])
def test_compressed_ros1_bags_are_read(tmp_path, compression):
    path = tmp_path / f"{compression}.bag"
    write_sequence(path, compression=compression)
    assert path.stat().st_size < 200_000  # the zero-filled clouds really were compressed
    with open_bag(path) as bag:
        assert bag.compression == compression
        assert bag.frame_at("OS0", 100.4).points["x"][0] == 4
        assert len(list(bag.frames())) == len(OS0_TIMES) + len(AVIA_TIMES)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("truncate", "truncated, damaged or unindexed"),
        ("garbage", "not a ROS1 .bag"),
        ("empty", "empty"),
        ("missing", "no such file"),
    ],
)
def test_damaged_bags_give_a_clear_error(tmp_path, damage, message):
    path = tmp_path / "bad.bag"
    write_sequence(path)
    data = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path = tmp_path / "bad.db3x"
        path.write_bytes(b"\x00garbage" * 100)
    elif damage == "empty":
        path.write_bytes(b"")
    else:
        path = tmp_path / "nope.bag"
    with pytest.raises(InputError, match=message) as err:
        open_bag(path)
    assert str(path.name) in str(err.value)
    cli = subprocess.run([sys.executable, "-m", "lidarbench", "info", str(path)], capture_output=True, text=True)
    assert cli.returncode == 2 and "Traceback" not in cli.stderr and path.name in cli.stderr


def test_ros2_folder_without_metadata_is_explained(tmp_path):
    path = tmp_path / "seq"
    write_sequence(path, "ros2")
    (path / "metadata.yaml").unlink()
    with pytest.raises(InputError, match="metadata.yaml"):
        open_bag(path)
    (db3,) = path.glob("*.db3")
    with open_bag(db3) as bag:  # the storage file alone is still readable
        assert bag.frame_at("OS0", 100.2).points["x"][0] == 2


def test_frames_outlive_the_bag(tmp_path):
    """Frames are zero-copy views of the mapped file; they must stay valid after the bag is closed."""
    path = tmp_path / "seq.bag"
    write_sequence(path)
    with open_bag(path) as bag:
        kept = [bag.frame_at("OS0", 100.9), *bag.frames(["Avia"])]
    import gc

    gc.collect()
    assert kept[0].raw["x"][0] == 5 and kept[0].points["x"].sum() == 5 * 2048
    assert [f.raw["x"][0] for f in kept[1:]] == [0, 1, 2, 3]
    assert not kept[0].raw.flags.writeable


def test_a_topic_recorded_on_two_connections_is_one_stream(tmp_path):
    """Two publishers (or two recording sessions) on one topic: one stream, merged in time order."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    t = store.types
    path = tmp_path / "two.bag"
    with Writer(path) as w:
        conns = [
            w.add_connection("/mavros/imu/data", "sensor_msgs/msg/Imu", typestore=store, callerid=name)
            for name in ("/node_a", "/node_b")
        ]
        for k in range(6):
            ns = 10**9 + k * 10**7
            stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            vec = t["geometry_msgs/msg/Vector3"](x=float(k), y=0.0, z=0.0)
            msg = t["sensor_msgs/msg/Imu"](
                header=t["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="imu"),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.zeros(9),
                angular_velocity=vec,
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=vec,
                linear_acceleration_covariance=np.zeros(9),
            )
            w.write(conns[k % 2], ns, store.serialize_ros1(msg, "sensor_msgs/msg/Imu"))
    with open_bag(path) as bag:
        assert bag.count("GNSS", "imu") == 6
        assert [f.angular_velocity[0] for f in bag.frames(["GNSS"], roles=("imu",))] == [0, 1, 2, 3, 4, 5]
        assert [bag.frame("GNSS", i, "imu").angular_velocity[0] for i in range(6)] == [0, 1, 2, 3, 4, 5]
        assert bag.frame_at("GNSS", 1.031, "imu").index == 3
        np.testing.assert_array_equal(bag.imu_series("GNSS").angular_velocity[:, 0], np.arange(6))
