"""`lidarbench view BAG` on a bag that is no TIERS recording: a ROS2 bag written here with topic
names and frame ids of some other robot. Every cloud topic is a lidar layer, the Imu topic a plot,
the PoseStamped / Odometry / NavSatFix topics paths; checked on the server-side scene state with
the viewer in headless Chromium."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from headless import canvas_variance, chromium
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.bags.writer import BagWriter
from lidarbench.web.viewer.app import ViewerApp
from lidarbench.web.viewer.data import ViewerSettings, bag_name
from lidarbench.web.viewer.links import viewer_link
from viewer_support import open_tab, until

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CLOUD_XYZI = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
TOPICS = {
    ("Velo", "points"): "/rover/front_lidar/cloud",
    ("OS1", "points"): "/rover/rear_lidar/cloud",
    ("OS0", "imu"): "/rover/imu/data",
    ("MOCAP", "pose"): "/rover/pose",
    ("Velo", "odometry"): "/rover/velocity_controller/odom",  # "velo" used to name it a VLP-16 stream
    ("GNSS", "fix"): "/rover/navsat/fix",
}


# The rover's mounting on /tf_static: the rear lidar looks backwards.
FRONT = ("rover_base", "front_lidar", (0.5, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))
REAR = ("rover_base", "rear_lidar", (-0.5, 0.0, 0.3), (0.0, 0.0, 1.0, 0.0))


def _write_generic_bag(path: Path, tf: bool = True) -> Path:
    rng = np.random.default_rng(11)
    with BagWriter(path, fmt="ros2", topics=TOPICS) as bag:
        if tf:
            bag.transforms("/tf_static", 1_650_000_000.0, [FRONT, REAR])
        for i in range(20):
            t = 1_650_000_000.0 + i * 0.1
            for sensor, frame in (("Velo", "front_lidar"), ("OS1", "rear_lidar")):
                cloud = np.zeros(3000, CLOUD_XYZI)
                cloud["x"], cloud["y"] = rng.uniform(-8, 8, (2, 3000))
                cloud["z"], cloud["intensity"] = rng.uniform(-1, 2, 3000), rng.uniform(0, 100, 3000)
                bag.pointcloud2(sensor, t, cloud, frame_id=frame)
            pos = (0.5 * i * 0.1, 0.2 * np.sin(i * 0.1), 0.0)
            bag.pose(t, pos, (0, 0, 0, 1), frame_id="map")
            bag.odometry("Velo", t, pos, (0, 0, 0, 1), frame_id="odom", child_frame_id="rover_base")
            bag.navsatfix(t, 60.45 + i * 1e-6, 22.28, 10.0, frame_id="navsat_link")
            if tf:  # the motion on /tf moves: no part of the mounting
                bag.transforms("/tf", t, [("odom", "rover_base", pos, (0, 0, 0, 1))])
            for k in range(10):
                bag.imu("OS0", t + k * 0.01, (0.01 * k, 0.0, 0.1), (0.0, 0.0, 9.81), frame_id="imu_link")
    return path


@pytest.fixture(scope="module")
def generic(tmp_path_factory):
    root = tmp_path_factory.mktemp("generic")
    bag = _write_generic_bag(root / "rover_run")
    bare = _write_generic_bag(root / "rover_notf", tf=False)
    app = ViewerApp(ViewerSettings(data_dir=root / "data", port=0, bags=(bag, bare)))
    with chromium() as browser:
        yield {"app": app, "browser": browser, "bag": bag, "bare": bare, "root": root}
    app.stop()


def test_the_reader_keeps_velocity_controller_odom_off_the_vlp16(generic):
    with open_bag(generic["bag"]) as bag:
        odom = next(s for s in bag.streams() if s.topic == "/rover/velocity_controller/odom")
        assert odom.sensor is None, "a velocity controller's odometry is no VLP-16 stream"
        assert bag.stamps("/rover/front_lidar/cloud").size == 20  # any topic is reachable by name


def test_a_generic_bag_shows_cloud_imu_and_pose_layers(generic, tmp_path):
    app = generic["app"]
    name = bag_name(generic["bag"])
    page, s = open_tab(generic, viewer_link(app.url, name))
    assert s.context.files.name == name and s.context.source is not None
    view = s.views["Browse"]
    assert set(view.toggles) == {"/rover/front_lidar/cloud", "/rover/rear_lidar/cloud"}
    s.seek(s.clock.start + 1.0)
    until(lambda: all(f"lidar/{k}" in view.nodes for k in view.toggles), what="a cloud per lidar topic")
    assert all(len(view.nodes[f"lidar/{k}"].points) > 1000 for k in view.toggles)
    # The IMU topic is a plot with the samples of the last 10 s.
    assert view.imu_sensor.value == "/rover/imu/data"
    until(lambda: view.imu_plot is not None and len(view.imu_plot.data[0]) > 50, what="the IMU plot")
    assert np.allclose(view.imu_plot.data[3][-5:], 0.1)
    # PoseStamped, Odometry and NavSatFix: each a path with a marker at the timeline's time.
    roles = {role for _, role in view.path_toggles}
    assert roles == {"pose", "odometry", "fix"}
    until(lambda: all(f"pose/{k}/{r}" in view.nodes for k, r in view.path_toggles), what="the pose paths")
    odom = view.nodes["pose//rover/velocity_controller/odom/odometry"]
    assert len(odom.points) == 19 and np.allclose(odom.points[-1, 1], [0.95, 0.2 * np.sin(1.9), 0.0], atol=1e-4)
    labels = [h.label for h in view.toggles.values()]
    assert any("/rover/front_lidar/cloud (PointCloud2)" in lb for lb in labels)
    # A generic bag's PoseStamped / NavSatFix are named by topic and type, not taken for MOCAP / GNSS.
    path_labels = " ".join(h.label for h in view.path_toggles.values())
    assert "/rover/pose (PoseStamped)" in path_labels and "/rover/navsat/fix (NavSatFix)" in path_labels
    assert "MOCAP" not in path_labels and "GNSS" not in path_labels
    assert "/rover/velocity_controller/odom (Odometry)" in path_labels
    assert "/rover/imu/data" in s.presence.content  # the timeline's presence rows name the topics
    # Both clouds in rover_base (the /tf_static mounting); the platform follows the odometry.
    assert "rover_base" in view.frames_note.content and "follows /rover/velocity_controller/odom" in \
        view.frames_note.content
    assert s.context.platform_topic == "/rover/velocity_controller/odom"
    rear = s.context.mount("/rover/rear_lidar/cloud")
    assert np.allclose(rear[:3, 3], REAR[2]) and np.allclose(rear[:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-9)
    with open_bag(generic["bag"]) as bag:
        t_cloud = float(bag.stamps("/rover/rear_lidar/cloud")[10])
    s.seek(t_cloud)
    until(lambda: np.allclose(view.nodes["platform"].position, [0.5, 0.2 * np.sin(1.0), 0.0], atol=1e-3),
          what="the platform at the odometry's pose")
    until(lambda: view._rendered.get("/rover/rear_lidar/cloud", ((),))[0] == (t_cloud,), what="the frame at t")
    with open_bag(generic["bag"]) as bag:
        raw = bag.frame_at("/rover/rear_lidar/cloud", t_cloud).points
    xyz = np.stack([raw["x"], raw["y"], raw["z"]], axis=1).astype(np.float64)
    # Every drawn point is a raw point through odometry pose @ mounting (float16 on the wire: ~1 cm).
    pose = s.context.track.pose(t_cloud) @ rear
    expected = xyz @ pose[:3, :3].T + pose[:3, 3]
    drawn = np.asarray(view.nodes["lidar//rover/rear_lidar/cloud"].points, dtype=np.float64)
    from scipy.spatial import cKDTree

    assert np.median(cKDTree(expected).query(drawn)[0]) < 0.01
    # The page, not the first canvas: the IMU panel's plot canvas comes first in this layout.
    png = page.screenshot(path=str(tmp_path / "generic.png"), timeout=90_000)
    assert canvas_variance(png) > 50.0
    page.close()


def test_without_tf_each_cloud_stays_in_its_own_frame_and_says_so(generic):
    app = generic["app"]
    page, s = open_tab(generic, viewer_link(app.url, bag_name(generic["bare"])))
    view = s.views["Browse"]
    assert "own frame" in view.frames_note.content and "front_lidar" in view.frames_note.content
    assert np.allclose(s.context.mount("/rover/rear_lidar/cloud"), np.eye(4))
    page.close()


def test_fixed_transforms_link_frames_and_motion_does_not():
    from lidarbench.pipeline.bags.poses import StampedTransform
    from lidarbench.pipeline.bags.tf import link_frames

    def tf(parent, child, x, static, stamp=0.0):
        m = np.eye(4)
        m[0, 3] = x
        return StampedTransform(stamp, parent, child, m, static)

    transforms = [tf("base", "lidar_a", 1.0, True), tf("mount", "lidar_b", 0.5, True)]
    # /tf republishing a fixed joint links; a moving transform does not.
    transforms += [tf("base", "mount", 2.0, False, k) for k in range(3)]
    transforms += [tf("odom", "base", 0.1 * k, False, k) for k in range(3)]
    links = link_frames(["lidar_a", "lidar_b", "camera"], transforms)
    assert links.root == "base" and links.unlinked == ("camera",)
    assert links.to_root["lidar_b"][0, 3] == pytest.approx(2.5) and links.to_root["lidar_a"][0, 3] == 1.0
    assert link_frames(["x", "y"], []).root is None
