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


def _write_generic_bag(path: Path) -> Path:
    rng = np.random.default_rng(11)
    with BagWriter(path, fmt="ros2", topics=TOPICS) as bag:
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
            for k in range(10):
                bag.imu("OS0", t + k * 0.01, (0.01 * k, 0.0, 0.1), (0.0, 0.0, 9.81), frame_id="imu_link")
    return path


@pytest.fixture(scope="module")
def generic(tmp_path_factory):
    root = tmp_path_factory.mktemp("generic")
    bag = _write_generic_bag(root / "rover_run")
    app = ViewerApp(ViewerSettings(data_dir=root / "data", port=0, bags=(bag,)))
    with chromium() as browser:
        yield {"app": app, "browser": browser, "bag": bag, "root": root}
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
    assert any("/rover/front_lidar/cloud" in lb for lb in labels)
    assert "/rover/imu/data" in s.presence.content  # the timeline's presence rows name the topics
    # The page, not the first canvas: the IMU panel's plot canvas comes first in this layout.
    png = page.screenshot(path=str(tmp_path / "generic.png"), timeout=90_000)
    assert canvas_variance(png) > 50.0
    page.close()
