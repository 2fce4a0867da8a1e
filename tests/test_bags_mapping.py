"""Topic-to-sensor mapping: both releases' names from the manifest, and inference for other names."""

from __future__ import annotations

import numpy as np
from lidarbench.pipeline.bags.layouts import L515_DTYPE, LIVOX_POINT_DTYPE, OUSTER_DTYPE, VELODYNE_DTYPE
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.bags.writer import BagWriter, topic_for
from lidarbench.pipeline.manifest import load_manifest

rng = np.random.default_rng(11)


def ouster(rows: int, cols: int = 32) -> np.ndarray:
    p = np.zeros(rows * cols, OUSTER_DTYPE)
    p["x"], p["y"], p["z"] = rng.normal(size=(3, p.size))
    p["ring"] = np.repeat(np.arange(rows), cols)
    return p


def velodyne(n: int = 320) -> np.ndarray:
    p = np.zeros(n, VELODYNE_DTYPE)
    p["x"], p["y"], p["z"] = rng.normal(size=(3, n))
    p["ring"] = np.arange(n) % 16
    return p


def livox_fov(n: int, half_v_deg: float, half_h_deg: float) -> np.ndarray:
    """Points spread over a field of view (elevation +-half_v, azimuth +-half_h) at 10 m."""
    el = np.radians(rng.uniform(-half_v_deg, half_v_deg, n))
    az = np.radians(rng.uniform(-half_h_deg, half_h_deg, n))
    p = np.zeros(n, LIVOX_POINT_DTYPE)
    p["x"], p["y"], p["z"] = 10 * np.cos(el) * np.cos(az), 10 * np.cos(el) * np.sin(az), 10 * np.sin(el)
    return p


def test_previous_release_topic_names_are_mapped(tmp_path):
    path = tmp_path / "prev.bag"
    with BagWriter(path, release="previous") as w:
        w.pointcloud2("OS0", 1.0, ouster(128), "os0_sensor", height=128)
        w.pointcloud2("OS1", 1.0, ouster(64), "os1_sensor", height=64)
        w.livox("Horizon", 1.0, livox_fov(300, 12, 40), "livox_frame")
        w.imu("OS1", 1.0, [0, 0, 0], [0, 0, 9.8], None, "os1_imu")
        w.image("OS1", "signal_image", 1.0, np.zeros((64, 32), np.uint16), "mono16", "os1_sensor")
    assert topic_for("previous", "OS1", "points") == "/os_cloud_nodee/points"
    with open_bag(path) as bag:
        assert bag.release == "previous"
        topics = {(i.sensor, i.role): i.topic for i in bag.streams()}
        assert topics == {
            ("OS0-128", "points"): "/os_cloud_node/points",
            ("OS1-64", "points"): "/os_cloud_nodee/points",
            ("Horizon", "points"): "/livox/lidar",
            ("OS1-64", "imu"): "/os_cloud_nodee/imu",
            ("OS1-64", "signal_image"): "/img_nodee/signal_image",
        }
        assert not any(i.inferred for i in bag.streams())
        assert len(bag.frame("OS1", 0)) == 64 * 32


def test_every_manifest_topic_of_both_releases_maps_back():
    manifest = load_manifest()
    for release in ("previous", "enhanced"):
        for t in manifest.topics_for(release):
            assert topic_for(release, t.sensor, t.role) == t.topic


def test_bag_with_other_topic_names_is_inferred(tmp_path):
    names = {
        ("OS0", "points"): "/lidar_a/points",
        ("OS0", "imu"): "/lidar_a/imu",
        ("OS1", "points"): "/lidar_b/cloud",
        ("Velo", "points"): "/front/scan_cloud",
        ("Avia", "points"): "/solid_1/lidar",
        ("Horizon", "points"): "/solid_2/lidar",
        ("Horizon", "imu"): "/solid_2/imu",
        ("L515", "points"): "/cam/points",
        ("MOCAP", "pose"): "/tracker/robot/pose",
        ("GNSS", "fix"): "/receiver/fix",
        ("OS0", "range_image"): "/lidar_a/range_image",
    }
    path = tmp_path / "renamed.bag"
    with BagWriter(path, topics=names) as w:
        # Horizon first, with neutral frame ids: only the field of view tells the two livox units apart.
        w.livox("Horizon", 2.0, livox_fov(2000, 12.5, 40.8), "livox_frame")
        w.livox("Avia", 2.0, livox_fov(2000, 38.6, 35.2), "livox_frame")
        w.imu("Horizon", 2.0, [0, 0, 0], [0, 0, 9.8], None, "imu_link")
        w.pointcloud2("OS0", 2.0, ouster(128), "laser_top", height=128)
        w.imu("OS0", 2.0, [0, 0, 0], [0, 0, 9.8], None, "imu_link")
        w.image("OS0", "range_image", 2.0, np.zeros((128, 32), np.uint16), "mono16", "laser_top")
        w.pointcloud2("OS1", 2.0, ouster(64), "laser_mid", height=1)  # unorganised: 64 rings counted
        w.pointcloud2("Velo", 2.0, velodyne(), "laser_front")
        w.pointcloud2("L515", 2.0, np.zeros(10, L515_DTYPE), "camera_depth_optical_frame")
        w.pose(2.0, [0, 0, 0], [0, 0, 0, 1])
        w.navsatfix(2.0, 60.0, 22.0, 5.0, "gps")
    with open_bag(path) as bag:
        assert bag.release is None
        got = {i.topic: (i.sensor, i.role) for i in bag.streams()}
        manifest = load_manifest()
        full = {s: s if s in ("MOCAP", "GNSS") else manifest.sensor(s).name for s, _ in names}
        expected = {topic: (full[s], r) for (s, r), topic in names.items()}
        assert got == expected
        assert all(i.inferred for i in bag.streams())
        assert set(bag.sensors) == {"OS0-128", "OS1-64", "VLP-16", "Avia", "Horizon", "L515", "MOCAP", "GNSS"}


def test_explicit_topic_map_for_names_nothing_can_infer(tmp_path):
    path = tmp_path / "odd.bag"
    with BagWriter(path, topics={("OS1", "points"): "/x"}) as w:
        w.pointcloud2("OS1", 2.0, np.zeros(10, L515_DTYPE), "f")  # a cloud that looks like a camera's
    with open_bag(path) as bag:
        assert bag.streams()[0].sensor == "L515"
    with open_bag(path, topics={"/x": ("OS1-64", "points")}) as bag:
        assert bag.streams()[0].sensor == "OS1-64" and len(bag.frame("OS1", 0)) == 10
