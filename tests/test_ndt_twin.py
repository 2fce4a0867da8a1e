"""`lidarbench localize BAG` end to end on a digital-twin bag (pipeline.twin): OS0 scans with
motion distortion, a map ray-cast from the twin's scene, the start from the bag's MOCAP pose;
the result is compared with the twin's exact OS0 trajectory."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lidarbench.pipeline.ndt.synthetic import LidarPattern, SyntheticScene
from lidarbench.pipeline.pointcloud import write_points
from lidarbench.pipeline.trajectory import read_trajectory
from scipy.interpolate import interp1d
from scipy.spatial.transform import Rotation, Slerp

pytestmark = pytest.mark.slow


def lidar_truth(base_tum: Path, extrinsics: Path, stamps: np.ndarray) -> np.ndarray:
    truth = read_trajectory(base_tum, "tum").trajectory
    mount = np.array(json.loads(extrinsics.read_text())["sensors"]["OS0"]["matrix"])
    poses = np.tile(np.eye(4), (len(stamps), 1, 1))
    poses[:, :3, :3] = Slerp(truth.stamps, Rotation.from_quat(truth.quaternions))(stamps).as_matrix()
    poses[:, :3, 3] = interp1d(truth.stamps, truth.positions, axis=0)(stamps)
    return poses @ mount


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    import open3d as o3d
    from lidarbench.pipeline.twin import SceneConfig, SimConfig, simulate

    out = tmp_path_factory.mktemp("ndt_twin")
    config = SimConfig(scene=SceneConfig("indoor_lab", seed=0), duration_s=3.0, sensors=("OS0",),
                       resolution="1024x10", imus=False, ouster_images=False)
    result = simulate(config, out)
    # the prior map: the scene ray-cast from poses along the truth path (what Algorithm 1 would give)
    stamps = read_trajectory(result.trajectory, "tum").trajectory.stamps
    viewpoints = lidar_truth(result.trajectory, result.extrinsics, stamps[:: max(1, len(stamps) // 8)])
    caster = SyntheticScene(o3d.io.read_triangle_mesh(str(result.mesh)))
    write_points(out / "map.pcd", caster.map_points(list(viewpoints), LidarPattern(), voxel=0.05))
    return result, out


def test_localize_twin_bag_meets_1cm_0_2deg(twin):
    result, out = twin
    tum = out / "os0.tum"
    cmd = [sys.executable, "-m", "lidarbench", "localize", str(result.bag), "--map", str(out / "map.pcd"),
           "--out", str(tum), "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["poor"] == 0 and summary["scans"] >= 25
    assert any("MOCAP" in n for n in summary["notes"])
    est = read_trajectory(tum, "tum").trajectory
    truth = lidar_truth(result.trajectory, result.extrinsics, est.stamps)
    et = np.linalg.norm(est.positions - truth[:, :3, 3], axis=1)
    rel = Rotation.from_quat(est.quaternions).inv() * Rotation.from_matrix(truth[:, :3, :3])
    er = np.degrees(np.linalg.norm(rel.as_rotvec(), axis=1))
    t_rmse, r_rmse = float(np.sqrt(np.mean(et**2))), float(np.sqrt(np.mean(er**2)))
    assert t_rmse <= 0.01 and r_rmse <= 0.2, (t_rmse, r_rmse)
