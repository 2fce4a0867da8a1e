"""`lidarbench info` on a written bag (the real CLI in a subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from lidarbench.pipeline.bags.layouts import L515_DTYPE, LIVOX_POINT_DTYPE, OUSTER_DTYPE, VELODYNE_DTYPE
from lidarbench.pipeline.bags.writer import BagWriter
from lidarbench.pipeline.manifest import load_manifest

CLOUDS = {
    "OS0": (OUSTER_DTYPE, 128 * 64, 128),
    "OS1": (OUSTER_DTYPE, 64 * 64, 64),
    "Velo": (VELODYNE_DTYPE, 900, 1),
    "L515": (L515_DTYPE, 300, 1),
}


def write_all_sensors(path, fmt="ros1"):
    with BagWriter(path, fmt=fmt) as w:
        for k in range(20):
            t = 50.0 + 0.1 * k
            for sensor, (dtype, n, height) in CLOUDS.items():
                w.pointcloud2(sensor, t, np.zeros(n, dtype), height=height)
            for sensor in ("Avia", "Horizon"):
                w.livox(sensor, t, np.zeros(1000 + 10 * k, LIVOX_POINT_DTYPE))
                w.imu(sensor, t, [0, 0, 0], [0, 0, 9.8])
            w.image("T265", "fisheye1_image", t, np.zeros((80, 84), np.uint8), "mono8", "t265_fisheye1")
            w.pose(t, [0, 0, 0], [0, 0, 0, 1])
            w.navsatfix(t, 60.0, 22.0, 3.0)
            for j in range(10):  # 100 Hz IMU
                w.imu("OS0", t + 0.01 * j, [0, 0, 0], [0, 0, 9.8])


def run_info(*args):
    out = subprocess.run([sys.executable, "-m", "lidarbench", "info", *map(str, args)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_info_lists_every_sensor(tmp_path):
    path = tmp_path / "all.bag"
    write_all_sensors(path)
    summary = json.loads(run_info(path, "--json"))
    every = [s.name for s in load_manifest().sensors] + ["MOCAP", "GNSS"]
    assert sorted(summary["sensors"]) == sorted(every) and summary["missing_sensors"] == []
    assert summary["release"] == "enhanced" and summary["format"] == "ros1" and summary["compression"] == "none"
    assert abs(summary["duration"] - 1.99) < 1e-6
    ppf = summary["points_per_frame"]
    assert ppf["OS0-128"]["mean"] == 128 * 64 and ppf["VLP-16"]["max"] == 900
    assert ppf["Avia"]["min"] == 1000 and ppf["Avia"]["max"] == 1190  # first and last frame are sampled
    rates = {(t["sensor"], t["role"]): t for t in summary["topics"]}
    assert abs(rates[("OS0-128", "imu")]["rate_hz"] - 100.0) < 0.1 and rates[("OS0-128", "imu")]["count"] == 200
    assert abs(rates[("OS0-128", "points")]["rate_hz"] - 10.0) < 1e-6

    text = run_info(path)
    for name in every:
        assert name in text
    assert "/os0_cloud_node/points" in text and "100.00 Hz" in text


def test_info_on_a_ros2_bag(tmp_path):
    path = tmp_path / "all"
    write_all_sensors(path, "ros2")
    summary = json.loads(run_info(path, "--json", "--samples", "2"))
    assert summary["format"] == "ros2" and len(summary["sensors"]) == 9
    assert summary["points_per_frame"]["Horizon"]["sampled"] == 2
