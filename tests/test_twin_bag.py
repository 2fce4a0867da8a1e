"""The twin's output as a user sees it: a bag with every sensor's enhanced-release topic, in the drivers'
layouts, readable by pipeline.bags and `lidarbench info`, with the truth beside it; seeded and reproducible."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from lidarbench.pipeline.bags.layouts import OUSTER_DTYPE, VELODYNE_DTYPE
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.progress import Cancelled, Progress
from lidarbench.pipeline.twin import MotionConfig, SceneConfig, SimConfig, cached, rebuild, simulate
from lidarbench.pipeline.twin.encode import RANGE_IMAGE_MM_PER_COUNT

QUICK_MOTION = MotionConfig(initial_still_s=0.5, ramp_s=0.5, stop_every_s=30.0)
EXPECTED = {
    "OS0-128": ["imu", "nearir_image", "points", "range_image", "reflectivity_image"],
    "OS1-64": ["imu", "points"],
    "VLP-16": ["points"],
    "Avia": ["imu", "points"],
    "Horizon": ["imu", "points"],
    "MOCAP": ["pose"],
}


def _config(seed: int = 3, **kw) -> SimConfig:
    base = {"duration_s": 1.5, "resolution": "512x10", "motion": QUICK_MOTION}
    base.update(kw)
    return SimConfig(scene=SceneConfig("indoor_lab", seed=seed), seed=seed, **base)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return simulate(_config(), tmp_path_factory.mktemp("twin"))


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_every_sensor_topic_is_in_the_bag(run):
    manifest = load_manifest()
    enhanced = {(t.sensor, t.role): t.topic for t in manifest.topics_for("enhanced")}
    with open_bag(run.bag) as bag:
        assert bag.release == "enhanced"
        found = {name: sorted({i.role for i in infos}) for name, infos in bag.sensors.items()}
        assert found == EXPECTED
        for info in bag.streams():
            assert info.topic == enhanced[(info.sensor, info.role)] and not info.inferred
        assert bag.count("OS0") == bag.count("Velo") == bag.count("Avia") == 14  # 10 Hz over 1.5 s, phase
        assert bag.count("OS0", "imu") == pytest.approx(150, abs=1)
        assert bag.count("Hori", "imu") == pytest.approx(300, abs=1)
    assert run.messages["/os0_cloud_node/points"] == 14


def test_lidarbench_info_lists_every_sensor(run):
    out = subprocess.run(
        [sys.executable, "-m", "lidarbench", "info", str(run.bag), "--json"], capture_output=True, text=True, check=True
    )
    summary = json.loads(out.stdout)
    assert summary["sensors"] == EXPECTED
    assert set(summary["missing_sensors"]) == {"L515", "T265"}
    ppf = summary["points_per_frame"]
    assert ppf["OS0-128"]["mean"] == 128 * 512 and ppf["OS1-64"]["mean"] == 64 * 512  # organised: all pixels
    assert 0.8 * 24000 < ppf["Avia"]["mean"] <= 24000


def test_ouster_cloud_and_images(run):
    with open_bag(run.bag) as bag:
        cloud = bag.frame("OS0", 5)
        assert (cloud.height, cloud.width) == (128, 512) and cloud.raw.dtype == OUSTER_DTYPE
        raw = cloud.raw.reshape(128, 512)
        assert np.all(raw["t"] == raw["t"][0]) and np.all(np.diff(raw["t"][0].astype(np.int64)) > 0)
        assert raw["t"][0, -1] == pytest.approx(511 / 5120 * 1e9, abs=1)
        assert np.array_equal(raw["ring"][:, 0], np.arange(128))
        valid = raw["range"] > 0
        r = np.sqrt(raw["x"] ** 2 + raw["y"] ** 2 + raw["z"] ** 2)
        assert np.allclose(r[valid], raw["range"][valid] / 1000, atol=1e-3)
        rng_img = bag.frame_at("OS0", cloud.stamp, "range_image")
        refl_img = bag.frame_at("OS0", cloud.stamp, "reflectivity_image")
        assert rng_img.stamp == cloud.stamp and rng_img.encoding == "mono16" and refl_img.encoding == "mono8"
        assert rng_img.image.shape == (128, 512)
        expected = np.minimum(np.round(raw["range"] / RANGE_IMAGE_MM_PER_COUNT), 65535)
        assert np.array_equal(rng_img.image, expected)
        assert np.array_equal(refl_img.image, np.minimum(raw["reflectivity"], 255))


def test_velodyne_and_livox_layouts(run):
    with open_bag(run.bag) as bag:
        velo = bag.frame("Velo", 3)
        assert velo.raw.dtype == VELODYNE_DTYPE and velo.height == 1
        assert set(np.unique(velo.raw["ring"])) == set(range(16))
        assert 0 <= velo.raw["time"].min() and velo.raw["time"].max() < 0.1
        avia = bag.frame("Avia", 3)
        assert avia.has_time and set(np.unique(avia.points["ring"])) == set(range(6))
        assert np.all(np.diff(avia.points["time"]) >= 0) and avia.points["time"].max() < 0.1


def test_bag_points_lie_on_the_truth_mesh(run):
    """Read a moving Velodyne frame back from the bag and place it with the truth (TUM is base_link; the
    mount from the extrinsics JSON; each point at its own time): it lands on the PLY mesh within noise."""
    cfg = SimConfig.from_dict(json.loads(run.config.read_text())["config"])
    _, motion, _ = rebuild(cfg)
    extr = json.loads(run.extrinsics.read_text())["sensors"]["Velo"]
    mount = np.array(extr["matrix"])
    mesh = o3d.t.geometry.TriangleMesh.from_legacy(o3d.io.read_triangle_mesh(str(run.mesh)))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    with open_bag(run.bag) as bag:
        frame = bag.frame_at("Velo", cfg.start_time + 1.2)
    assert frame.frame_id == extr["frame_id"]
    t = frame.stamp - cfg.start_time + frame.points["time"].astype(np.float64)
    assert np.linalg.norm(motion.kinematics(t[:1]).velocity) > 0.5
    rot, pos = motion.poses(t)
    world = pos + rot @ mount[:3, 3] + np.einsum("nij,nj->ni", rot @ mount[:3, :3], frame.xyz().astype(np.float64))
    d = scene.compute_distance(o3d.core.Tensor(world.astype(np.float32))).numpy()
    assert np.median(d) < 0.03 and np.percentile(d, 99) < 0.12
    tum = np.loadtxt(run.trajectory)
    assert np.allclose(np.diff(tum[:, 0]), 1 / 200, atol=1e-5)
    _, truth = motion.poses(tum[:, 0] - cfg.start_time)
    assert np.abs(tum[:, 1:4] - truth).max() < 1e-6  # stamps carry microseconds


def test_extrinsics_written_are_the_manifest_ones(run, tmp_path):
    manifest = load_manifest()
    used = json.loads(run.extrinsics.read_text())
    assert used["kind"] == "published"
    for key, e in used["sensors"].items():
        assert np.allclose(e["matrix"], manifest.extrinsic(key).matrix())
    perturbed = simulate(_config(sensors=("Velo",), duration_s=0.3, extrinsics="perturbed"), tmp_path)
    p = json.loads(perturbed.extrinsics.read_text())["sensors"]["Velo"]
    shift = np.linalg.norm(np.array(p["translation"]) - manifest.extrinsic("Velo").translation)
    assert 0.001 < shift < 0.06


def test_seeded_runs_are_reproducible(run, tmp_path):
    again = simulate(_config(), tmp_path / "a")
    for name in ("bag", "trajectory", "mesh", "extrinsics", "config"):
        assert _sha(getattr(again, name)) == _sha(getattr(run, name)), name
    alone = simulate(_config(sensors=("Velo",)), tmp_path / "c")  # a sensor subset leaves Velo unchanged
    with open_bag(alone.bag) as b, open_bag(run.bag) as a:
        assert b.count("Velo") == a.count("Velo")
        assert all(np.array_equal(a.frame("Velo", i).raw, b.frame("Velo", i).raw) for i in (0, 7))
    other = simulate(_config(seed=4, duration_s=0.5, sensors=("Avia",)), tmp_path / "b")
    with open_bag(other.bag) as b, open_bag(run.bag) as a:
        assert not np.array_equal(a.frame("Avia", 0).xyz()[:100], b.frame("Avia", 0).xyz()[:100])


def test_cached_result_matches_only_the_same_config(run):
    hit = cached(_config(), run.bag.parent)
    assert hit is not None and hit.bag == run.bag and hit.messages == run.messages and hit.rays == run.rays
    assert cached(_config(duration_s=1.0), run.bag.parent) is None
    assert cached(_config(extrinsics="nominal"), run.bag.parent) is None


def test_ros2_output(tmp_path):
    res = simulate(_config(sensors=("OS1", "Hori"), duration_s=0.5, fmt="ros2"), tmp_path)
    assert res.bag.is_dir()
    with open_bag(res.bag) as bag:
        assert {"OS1-64", "Horizon", "MOCAP"} <= set(bag.sensors)
        assert bag.frame("OS1", 0).height == 64
        assert len(bag.frame("Hori", 0)) > 1000


def test_cli_choices_match_the_library():
    """The command keeps its own copies (to stay import-light); they must not drift from the twin's."""
    from lidarbench.pipeline.twin import LIDAR_KEYS, RESOLUTIONS, SCENES

    from lidarbench.commands import simulate as cmd

    assert cmd.SCENES == SCENES and cmd.SENSORS == LIDAR_KEYS and cmd.RESOLUTIONS == tuple(RESOLUTIONS)
    out = subprocess.run(
        [sys.executable, "-c", "import sys, lidarbench.cli as c; c.build_parser(); print('open3d' in sys.modules)"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert out.stdout.strip() == "False"


def test_cli_simulate(tmp_path):
    cmd = [sys.executable, "-m", "lidarbench", "simulate", "--scene", "road", "--duration", "0.5", "--seed", "7"]
    out = subprocess.run(
        [*cmd, "--out", str(tmp_path), "--sensors", "velo,Avia", "--json"], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert Path(summary["bag"]).name == "twin_road_7.bag" and Path(summary["bag"]).exists()
    assert summary["messages"]["/mavros/global_position/global"] >= 2  # road: GNSS instead of MOCAP
    assert "/vrpn_client_node/optitest/pose" not in summary["messages"]
    again = subprocess.run([*cmd, "--out", str(tmp_path)], capture_output=True, text=True)
    assert again.returncode == 2 and "already exists" in again.stderr
    bag = Path(summary["bag"])
    mtime = bag.stat().st_mtime_ns
    reused = subprocess.run([*cmd, "--out", str(tmp_path), "--sensors", "velo,Avia", "--reuse"], capture_output=True)
    assert reused.returncode == 0 and bag.stat().st_mtime_ns == mtime  # same config: kept, not rebuilt
    bad = subprocess.run([*cmd, "--out", str(tmp_path), "--sensors", "OS9"], capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown sensor 'OS9'" in bad.stderr


def test_cancel_leaves_no_partial_bag(tmp_path):
    seen = []
    progress = Progress(report=lambda stage, f, m: seen.append(f), should_stop=lambda: len(seen) >= 3)
    with pytest.raises(Cancelled):
        simulate(_config(sensors=("Velo",), duration_s=1.0), tmp_path, progress)
    assert seen and max(seen) < 1.0
    assert not list(tmp_path.glob("*.bag"))
