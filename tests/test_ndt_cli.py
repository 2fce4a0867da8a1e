"""`lidarbench localize --scans DIR --init INIT.tum` end to end on PCD files, through the real CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lidarbench.pipeline.geometry import matrices_to_pose, pose_matrices, ypr_matrix
from lidarbench.pipeline.ndt.synthetic import LidarPattern, SyntheticScene, default_viewpoints, trajectory
from lidarbench.pipeline.pointcloud import write_points
from lidarbench.pipeline.trajectory import Trajectory, read_trajectory, write_tum

SCAN = LidarPattern(rings=64, columns=1024)
N = 6


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("ndt_cli")
    scene = SyntheticScene()
    write_points(root / "map.pcd", scene.map_points(default_viewpoints(), SCAN, voxel=0.05))
    stamps, poses = trajectory(N)
    stamps = stamps + 1_700_000_000.0
    scans = root / "scans"
    scans.mkdir()
    rng = np.random.default_rng(1)
    for i, pose in enumerate(poses):
        write_points(scans / f"scan_{i:03d}.pcd", scene.scan(pose, SCAN, range_noise=0.01, rng=rng))
    return {"root": root, "stamps": stamps, "poses": poses}


def lidarbench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lidarbench", *args], capture_output=True, text=True, timeout=300)


def write_init(path: Path, stamps: np.ndarray, poses: np.ndarray) -> Path:
    pos, quat = matrices_to_pose(poses)
    write_tum(path, Trajectory(stamps, pos, quat))
    return path


def check_output(out: Path, stamps: np.ndarray, truth: np.ndarray) -> None:
    est = read_trajectory(out, "tum", min_poses=1).trajectory
    assert np.allclose(est.stamps, stamps, atol=1e-6)
    got = pose_matrices(est.positions, est.quaternions)
    assert np.abs(got[:, :3, 3] - truth[:, :3, 3]).max() < 0.01
    fit = out.with_name(out.stem + ".fitness.csv").read_text().splitlines()
    assert len(fit) == len(stamps) + 1 and fit[0].startswith("stamp,fitness")


def test_one_guess_per_scan(workspace):
    root, stamps, poses = workspace["root"], workspace["stamps"], workspace["poses"]
    rng = np.random.default_rng(2)
    guesses = np.stack([p @ ypr_matrix(*rng.uniform(-0.2, 0.2, 3), *np.radians(rng.uniform(-3, 3, 3))) for p in poses])
    init = write_init(root / "init_each.tum", stamps, guesses)
    out = root / "out_each" / "gt.tum"
    proc = lidarbench("localize", "--map", str(root / "map.pcd"), "--scans", str(root / "scans"),
                      "--init", str(init), "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["scans"] == N and summary["poor"] == 0
    assert "%" in proc.stderr  # the progress bar
    check_output(out, stamps, poses)


def test_one_pose_sequential_mode(workspace):
    root, stamps, poses = workspace["root"], workspace["stamps"], workspace["poses"]
    init = write_init(root / "init_one.tum", stamps[:1], poses[:1])
    out = root / "out_seq.tum"
    proc = lidarbench("localize", "--map", str(root / "map.pcd"), "--scans", str(root / "scans"),
                      "--init", str(init), "--out", str(out), "--rate", "10")
    assert proc.returncode == 0, proc.stderr
    assert f"{N} scans, 0 poor" in proc.stdout
    # file names are not stamps: first INIT stamp + i / rate
    check_output(out, stamps[0] + np.arange(N) / 10.0, poses)


def test_errors_name_the_problem(workspace, tmp_path):
    root = workspace["root"]
    init = write_init(tmp_path / "two.tum", workspace["stamps"][:2], workspace["poses"][:2])
    proc = lidarbench("localize", "--map", str(root / "map.pcd"), "--scans", str(root / "scans"),
                      "--init", str(init), "--out", str(tmp_path / "o.tum"))
    assert proc.returncode != 0 and "6 scans but the initial-pose file has 2 poses" in proc.stderr
    proc = lidarbench("localize", "--map", str(tmp_path / "nope.pcd"), "--scans", str(root / "scans"),
                      "--init", str(init), "--out", str(tmp_path / "o.tum"))
    assert proc.returncode != 0 and "nope.pcd" in proc.stderr
    bad = tmp_path / "bad.tum"
    bad.write_text("0 1 2 3 0 0 0 1\nnot a pose line\n")
    proc = lidarbench("localize", "--map", str(root / "map.pcd"), "--scans", str(root / "scans"),
                      "--init", str(bad), "--out", str(tmp_path / "o.tum"))
    assert proc.returncode != 0 and "bad.tum:2" in proc.stderr
    proc = lidarbench("localize", "--map", str(root / "map.pcd"), "--out", str(tmp_path / "o.tum"))
    assert proc.returncode != 0 and "either BAG or --scans" in proc.stderr
    assert not (tmp_path / "o.tum").exists()
