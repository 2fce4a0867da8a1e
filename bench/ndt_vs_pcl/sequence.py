"""Bench: sequential NDT localisation of a digital-twin bag's OS0-128 scans (2048 x 128, motion
distortion, deskewed by the motion model), per-scan wall and CPU time and error vs the exact truth.

    .venv/bin/python bench/ndt_vs_pcl/sequence.py [--scene indoor_lab] [--duration 4]

The map is the twin's scene ray-cast from poses along the truth path (a stand-in for Algorithm 1)."""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the synthetic NDT scene is a test helper
warnings.filterwarnings("ignore", message=".*TBB threading layer.*")


def lidar_truth(base_tum: Path, extrinsics: Path, stamps: np.ndarray) -> np.ndarray:
    from lidarbench.pipeline.trajectory import read_trajectory
    from scipy.interpolate import interp1d
    from scipy.spatial.transform import Rotation, Slerp

    truth = read_trajectory(base_tum, "tum").trajectory
    mount = np.array(json.loads(extrinsics.read_text())["sensors"]["OS0"]["matrix"])
    poses = np.tile(np.eye(4), (len(stamps), 1, 1))
    poses[:, :3, :3] = Slerp(truth.stamps, Rotation.from_quat(truth.quaternions))(stamps).as_matrix()
    poses[:, :3, 3] = interp1d(truth.stamps, truth.positions, axis=0)(stamps)
    return poses @ mount


def main() -> int:
    import open3d as o3d
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.ndt import NdtConfig, NdtMap, initial_from_bag, localize_sequence
    from lidarbench.pipeline.ndt.sources import bag_scans
    from lidarbench.pipeline.trajectory import read_trajectory
    from lidarbench.pipeline.twin import SceneConfig, SimConfig, simulate
    from ndt_synthetic import LidarPattern, SyntheticScene
    from scipy.spatial.transform import Rotation

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="indoor_lab")
    ap.add_argument("--duration", type=float, default=4.0)
    args = ap.parse_args()
    out = ROOT / "bench" / "out" / "ndt_sequence" / args.scene
    out.mkdir(parents=True, exist_ok=True)
    sim = simulate(SimConfig(scene=SceneConfig(args.scene), duration_s=args.duration, sensors=("OS0",),
                             imus=False, ouster_images=False), out)
    stamps = read_trajectory(sim.trajectory, "tum").trajectory.stamps
    caster = SyntheticScene(o3d.io.read_triangle_mesh(str(sim.mesh)))
    views = lidar_truth(sim.trajectory, sim.extrinsics, stamps[:: max(1, len(stamps) // 8)])
    config = NdtConfig()
    ndt_map = NdtMap.build(caster.map_points(list(views), LidarPattern(), voxel=0.05), config)
    with open_bag(sim.bag) as bag:
        start = initial_from_bag(bag)
        scans = list(bag_scans(bag))
    cpu, wall = time.process_time(), time.perf_counter()
    res = localize_sequence(ndt_map, scans, start.pose, config)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    truth = lidar_truth(sim.trajectory, sim.extrinsics, res.stamps)
    et = np.linalg.norm(res.poses[:, :3, 3] - truth[:, :3, 3], axis=1)
    rel = Rotation.from_matrix(res.poses[:, :3, :3]).inv() * Rotation.from_matrix(truth[:, :3, :3])
    er = np.degrees(np.linalg.norm(rel.as_rotvec(), axis=1))
    print(f"{len(scans)} scans of {len(scans[0][1])} points; {len(ndt_map)} NDT cells; start: {start.source}")
    print(f"per scan: median wall {np.median(res.seconds) * 1e3:.1f} ms ({1 / np.median(res.seconds):.1f} Hz), "
          f"mean wall {wall / len(scans) * 1e3:.1f} ms, mean CPU {cpu / len(scans) * 1e3:.1f} ms; "
          f"median iterations {np.median(res.iterations):.0f}; poor matches {int(res.poor.sum())}")
    print(f"error vs truth: translation RMSE {np.sqrt(np.mean(et**2)) * 1e3:.2f} mm (max {et.max() * 1e3:.2f}), "
          f"rotation RMSE {np.sqrt(np.mean(er**2)):.3f} deg (max {er.max():.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
