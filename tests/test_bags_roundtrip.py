"""Write-then-read round trips through real rosbags bags (ROS1 .bag, ROS2 sqlite3 and mcap) for every
message type the TIERS bags carry."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.bags.frames import FixFrame, ImageFrame, ImuFrame, OdometryFrame, PointFrame, PoseFrame
from lidarbench.pipeline.bags.geodesy import enu_to_geodetic, geodetic_to_enu
from lidarbench.pipeline.bags.layouts import (
    L515_DTYPE,
    LIVOX_POINT_DTYPE,
    OUSTER_DTYPE,
    VELODYNE_DTYPE,
    VELODYNE_LEGACY_DTYPE,
)
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.bags.writer import BagWriter

FORMATS = [("ros1", "sqlite3", "rt.bag"), ("ros2", "sqlite3", "rt_db3"), ("ros2", "mcap", "rt_mcap")]
T0 = 1_650_000_000.125
rng = np.random.default_rng(7)


def ouster_cloud(rows: int, cols: int) -> np.ndarray:
    p = np.zeros(rows * cols, OUSTER_DTYPE)
    p["x"], p["y"], p["z"] = rng.normal(size=(3, p.size)).astype(np.float32)
    p["intensity"] = rng.uniform(0, 3000, p.size)
    p["t"] = np.tile(np.arange(cols, dtype=np.uint32) * 48_828, rows)  # ns, 2048 columns per 100 ms
    p["reflectivity"] = rng.integers(0, 65535, p.size)
    p["ring"] = np.repeat(np.arange(rows), cols)
    p["ambient"] = rng.integers(0, 65535, p.size)
    p["range"] = rng.integers(0, 50_000, p.size)
    return p


def velodyne_cloud(n: int, legacy: bool = False) -> np.ndarray:
    p = np.zeros(n, VELODYNE_LEGACY_DTYPE if legacy else VELODYNE_DTYPE)
    p["x"], p["y"], p["z"] = rng.normal(size=(3, n)).astype(np.float32)
    p["intensity"] = rng.uniform(0, 255, n)
    p["ring"] = np.arange(n) % 16
    if not legacy:
        p["time"] = np.linspace(0.0, 0.0999, n, dtype=np.float32)
    return p


def livox_cloud(n: int) -> np.ndarray:
    p = np.zeros(n, LIVOX_POINT_DTYPE)
    p["offset_time"] = np.linspace(0, 99_999_000, n).astype(np.uint32)
    p["x"], p["y"], p["z"] = rng.normal(size=(3, n)).astype(np.float32)
    p["reflectivity"] = rng.integers(0, 255, n)
    p["tag"] = rng.integers(0, 48, n)
    p["line"] = np.arange(n) % 6
    return p


def l515_cloud(n: int) -> np.ndarray:
    p = np.zeros(n, L515_DTYPE)
    p["x"], p["y"], p["z"] = rng.uniform(0.2, 9.0, size=(3, n)).astype(np.float32)
    p["rgb"] = rng.uniform(size=n).astype(np.float32)
    return p


@pytest.mark.parametrize(("fmt", "storage", "name"), FORMATS)
def test_every_message_type_round_trips(tmp_path, fmt, storage, name):
    os0 = ouster_cloud(128, 64)
    velo = velodyne_cloud(300)
    avia, l515 = livox_cloud(1000), l515_cloud(50)
    images = {
        "range_image": (np.arange(128 * 64, dtype=np.uint16).reshape(128, 64), "mono16"),
        "reflectivity_image": (rng.integers(0, 255, (128, 64), dtype=np.uint8), "mono8"),
        "nearir_image": (rng.uniform(size=(128, 64)).astype(np.float32), "32FC1"),
    }
    color = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    depth = rng.integers(0, 9000, (48, 64), dtype=np.uint16)
    path = tmp_path / name
    with BagWriter(path, fmt=fmt, storage=storage) as w:
        w.pointcloud2("OS0", T0, os0, "os0_sensor", height=128)
        w.pointcloud2("Velo", T0 + 0.01, velo, "velodyne")
        w.livox("Avia", T0 + 0.02, avia, "avia_frame", timebase_ns=int(round((T0 + 0.02) * 1e9)))
        w.pointcloud2("L515", T0 + 0.03, l515, "l515_depth_optical_frame")
        w.imu("OS0", T0 + 0.04, [0.1, -0.2, 0.3], [0.5, 0.25, 9.81], None, "os0_imu")
        w.imu("Avia", T0 + 0.05, [1, 2, 3], [4, 5, 6], [0, 0, np.sin(0.25), np.cos(0.25)], "avia_frame")
        w.pose(T0 + 0.06, [1.5, -2.0, 0.75], [0.0, 0.0, 0.6, 0.8])
        w.navsatfix(T0 + 0.07, 60.45, 22.28, 40.0, "gps")
        w.navsatfix(T0 + 0.08, 60.45 + 1e-4, 22.28 + 2e-4, 41.5, "gps")
        w.odometry("T265", T0 + 0.09, [3, 2, 1], [0, 0, 0, 1], "t265_odom", "t265_pose", linear_velocity=[1, 0, 0])
        for role, (img, enc) in images.items():
            w.image("OS0", role, T0 + 0.1, img, enc, "os0_sensor")
        w.image("L515", "color_image", T0 + 0.11, color, "rgb8", "l515_color")
        w.image("L515", "depth_image", T0 + 0.12, depth, "16UC1", "l515_depth")
        w.image("T265", "fisheye1_image", T0 + 0.13, color[..., 0], "mono8", "t265_fisheye1")

    with open_bag(path) as bag:
        assert bag.fmt == fmt and bag.release == "enhanced"
        f = bag.frame("OS0", 0)
        assert isinstance(f, PointFrame) and (f.height, f.width) == (128, 64)
        assert f.raw.tobytes() == os0.tobytes() and f.frame_id == "os0_sensor"
        assert abs(f.stamp - T0) < 1e-6
        np.testing.assert_array_equal(f.points["x"], os0["x"])
        np.testing.assert_array_equal(f.points["ring"], os0["ring"])
        np.testing.assert_allclose(f.points["time"], os0["t"] * 1e-9, rtol=1e-6)
        np.testing.assert_array_equal(f.points["intensity"], os0["intensity"])

        f = bag.frame("Velo", 0)
        np.testing.assert_array_equal(f.points["time"], velo["time"])
        np.testing.assert_array_equal(f.points["ring"], velo["ring"])
        assert f.has_time and f.raw.dtype == VELODYNE_DTYPE

        f = bag.frame("Avia", 0)
        assert f.raw.tobytes() == avia.tobytes() and f.frame_id == "avia_frame"
        np.testing.assert_allclose(f.points["time"], avia["offset_time"] * 1e-9, rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(f.points["ring"], avia["line"])
        np.testing.assert_array_equal(f.points["intensity"], avia["reflectivity"])

        f = bag.frame("L515", 0)
        np.testing.assert_array_equal(f.raw["rgb"], l515["rgb"])
        assert not f.has_time and not f.has_ring

        imu = bag.frame("OS0", 0, role="imu")
        assert isinstance(imu, ImuFrame) and imu.orientation_xyzw is None
        np.testing.assert_array_equal(imu.angular_velocity, [0.1, -0.2, 0.3])
        np.testing.assert_array_equal(imu.linear_acceleration, [0.5, 0.25, 9.81])
        imu = bag.frame("Avia", 0, role="imu")
        np.testing.assert_allclose(imu.orientation_xyzw, [0, 0, np.sin(0.25), np.cos(0.25)])

        pose = bag.frame("MOCAP", 0, role="pose")
        assert isinstance(pose, PoseFrame) and pose.frame_id == "world"
        np.testing.assert_array_equal(pose.position, [1.5, -2.0, 0.75])
        np.testing.assert_array_equal(pose.quaternion_xyzw, [0.0, 0.0, 0.6, 0.8])

        fix0, fix1 = bag.frame("GNSS", 0, role="fix"), bag.frame("GNSS", 1, role="fix")
        assert isinstance(fix1, FixFrame) and fix1.origin_llh == (60.45, 22.28, 40.0)
        np.testing.assert_allclose(fix0.enu, 0.0, atol=1e-9)
        # 1e-4 deg of latitude is ~11.1 m north at 60 N; 2e-4 deg of longitude ~11.0 m east.
        assert 11.0 < fix1.enu[1] < 11.3 and 10.9 < fix1.enu[0] < 11.2 and abs(fix1.enu[2] - 1.5) < 0.05

        odo = bag.frame("T265", 0, role="odometry")
        assert isinstance(odo, OdometryFrame) and odo.child_frame_id == "t265_pose"
        np.testing.assert_array_equal(odo.position, [3, 2, 1])
        np.testing.assert_array_equal(odo.linear_velocity, [1, 0, 0])

        for role, (img, enc) in images.items():
            got = bag.frame("OS0", 0, role=role)
            assert isinstance(got, ImageFrame) and got.encoding == enc
            np.testing.assert_array_equal(got.image, img)
            assert got.image.dtype == img.dtype
        np.testing.assert_array_equal(bag.frame("L515", 0, role="color_image").image, color)
        np.testing.assert_array_equal(bag.frame("L515", 0, role="depth_image").image, depth)
        np.testing.assert_array_equal(bag.frame("T265", 0, role="fisheye1_image").image, color[..., 0])


def test_legacy_velodyne_layout_reads_without_time(tmp_path):
    legacy = velodyne_cloud(100, legacy=True)
    path = tmp_path / "legacy.bag"
    with BagWriter(path) as w:
        w.pointcloud2("Velo", T0, legacy, "velodyne")
    with open_bag(path) as bag:
        f = bag.frame("VLP-16", 0)
        assert f.raw.dtype.itemsize == 32 and not f.has_time and f.has_ring
        np.testing.assert_array_equal(f.points["ring"], legacy["ring"])
        np.testing.assert_array_equal(f.points["time"], 0.0)


def test_any_pointcloud2_by_fields_including_big_endian_and_padded_rows(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    t = store.types
    n, rows = 6, 2
    dt = np.dtype(
        {
            "names": ["z", "x", "y", "intensity", "time"],
            "formats": [">f8", ">f4", ">f4", ">u2", ">f4"],
            "offsets": [0, 8, 12, 16, 18],
            "itemsize": 24,
        }
    )
    cloud = np.zeros(n, dt)
    cloud["x"], cloud["y"], cloud["z"] = np.arange(n), -np.arange(n), 0.5 * np.arange(n)
    cloud["intensity"], cloud["time"] = np.arange(n) * 100, np.arange(n) * 0.01
    row_step = (n // rows) * 24 + 8  # each row padded by 8 bytes
    data = np.zeros(rows * row_step, np.uint8)
    for r in range(rows):
        data[r * row_step : r * row_step + 72] = np.frombuffer(cloud[r * 3 : r * 3 + 3].tobytes(), np.uint8)
    fields = [
        t["sensor_msgs/msg/PointField"](name=nm, offset=o, datatype=d, count=1)
        for nm, o, d in [("z", 0, 8), ("x", 8, 7), ("y", 12, 7), ("intensity", 16, 4), ("time", 18, 7)]
    ]
    header = t["std_msgs/msg/Header"](seq=0, stamp=t["builtin_interfaces/msg/Time"](sec=5, nanosec=0), frame_id="f")
    msg = t["sensor_msgs/msg/PointCloud2"](
        header=header,
        height=rows,
        width=n // rows,
        fields=fields,
        is_bigendian=True,
        point_step=24,
        row_step=row_step,
        data=data,
        is_dense=True,
    )
    path = tmp_path / "custom.bag"
    with Writer(path) as w:
        conn = w.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=store)
        w.write(conn, 5_000_000_000, store.serialize_ros1(msg, "sensor_msgs/msg/PointCloud2"))
    with open_bag(path) as bag:
        f = bag.frame("VLP-16", 0)
        np.testing.assert_array_equal(f.points["x"], np.arange(n))
        np.testing.assert_array_equal(f.points["z"], 0.5 * np.arange(n))
        np.testing.assert_array_equal(f.points["intensity"], np.arange(n) * 100)
        np.testing.assert_allclose(f.points["time"], np.arange(n) * 0.01, rtol=1e-6)


def test_enu_conversion_inverts():
    origin = (60.4518, 22.2666, 35.0)
    enu = np.array([[100.0, -250.0, 3.0], [0.0, 0.0, 0.0], [-1234.5, 987.6, -12.0]])
    llh = enu_to_geodetic(enu, origin)
    np.testing.assert_allclose(geodetic_to_enu(llh[:, 0], llh[:, 1], llh[:, 2], origin), enu, atol=1e-6)


@pytest.mark.parametrize(("fmt", "storage", "name"), FORMATS)
def test_imu_series_matches_message_by_message_decoding(tmp_path, fmt, storage, name):
    t = T0 + np.arange(50) * 0.01
    gyro, accel = rng.normal(size=(50, 3)), rng.normal(size=(50, 3)) + [0, 0, 9.81]
    quats = rng.normal(size=(50, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    path = tmp_path / name
    with BagWriter(path, fmt=fmt, storage=storage) as w:
        for i in range(50):
            w.imu("OS1", t[i], gyro[i], accel[i], None, "os1_imu_frame_with_a_long_name")
            w.imu("Avia", t[i], gyro[i], accel[i], quats[i], "a")  # short frame id: other CDR padding
    with open_bag(path) as bag:
        series = bag.imu_series("OS1")
        assert len(series) == 50 and series.frame_id == "os1_imu_frame_with_a_long_name"
        np.testing.assert_allclose(series.stamps, t, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(series.angular_velocity, gyro)
        np.testing.assert_array_equal(series.linear_acceleration, accel)
        assert np.isnan(series.orientation_xyzw).all()
        avia = bag.imu_series("Avia", start=t[10], stop=t[20])
        np.testing.assert_array_equal(avia.orientation_xyzw, quats[10:20])
        one = bag.frame("Avia", 15, role="imu")
        np.testing.assert_array_equal(avia.linear_acceleration[5], one.linear_acceleration)
