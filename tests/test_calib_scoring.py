"""A chosen calibration (calibration.json) is used by scoring: `lidarbench ape --extrinsic-kind FILE`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from lidarbench.pipeline.geometry import invert, matrices_to_pose, pose_matrices, ypr_matrix
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.trajectory import Trajectory, read_trajectory, write_tum
from repo import REPO_ROOT

GT = REPO_ROOT / "data" / "tiers" / "ground_truth" / "GT_indoor06.csv"


def _ape(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lidarbench", "ape", *args], capture_output=True, text=True,
                          check=False)


def test_ape_applies_the_extrinsic_of_a_calibration_file(tmp_path: Path) -> None:
    ref = read_trajectory(GT).trajectory.subset(np.arange(0, 14872, 10))
    calibrated = ypr_matrix(0.05, 0.6, -0.02, 2.3, 0.02, -0.01)  # OS1 -> base_link, away from the published
    # The sensor's poses: T_world_sensor = T_world_base @ E, so that applying E^-1 gives base_link back.
    sensor = pose_matrices(ref.positions, ref.quaternions) @ calibrated
    est = Trajectory(ref.stamps, *matrices_to_pose(sensor))
    write_tum(tmp_path / "est.tum", est)
    write_tum(tmp_path / "base.tum", ref)
    # GT_indoor06 repeats stamps, so even its own subset matches some neighbours: that is the floor.
    floor = json.loads(_ape(str(GT), str(tmp_path / "base.tum"), "--json").stdout)["rmse"]
    calib = tmp_path / "calibration.json"
    calib.write_text(json.dumps({"sensors": [{"sensor": "OS1-64", "matrix": calibrated.tolist()}]}))
    with_file = _ape(str(GT), str(tmp_path / "est.tum"), "--extrinsic", "OS1", "--extrinsic-kind", str(calib),
                     "--json")
    assert with_file.returncode == 0, with_file.stderr
    assert abs(json.loads(with_file.stdout)["rmse"] - floor) < 1e-6
    published = _ape(str(GT), str(tmp_path / "est.tum"), "--extrinsic", "OS1", "--json")
    assert json.loads(published.stdout)["rmse"] > floor + 0.01
    assert np.allclose(invert(invert(calibrated)), calibrated)


def test_a_calibration_without_the_sensor_is_a_clear_error(tmp_path: Path) -> None:
    calib = tmp_path / "calibration.json"
    calib.write_text(json.dumps({"sensors": [{"sensor": "Avia", "matrix": np.eye(4).tolist()}]}))
    proc = _ape(str(GT), str(GT), "--extrinsic", "OS1", "--extrinsic-kind", str(calib))
    assert proc.returncode == 2 and "has no extrinsic for OS1-64" in proc.stderr
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    proc = _ape(str(GT), str(GT), "--extrinsic", "OS1", "--extrinsic-kind", str(broken))
    assert proc.returncode == 2 and "broken.json" in proc.stderr and "Traceback" not in proc.stderr


def test_reading_a_calibration_stays_import_light(tmp_path: Path) -> None:
    calib = tmp_path / "calibration.json"
    calib.write_text(json.dumps({"sensors": [{"sensor": "OS1-64", "matrix": np.eye(4).tolist()}]}))
    code = (f"import sys; from lidarbench.cli import main; main(['ape', {str(GT)!r}, {str(GT)!r}, '--extrinsic', "
            f"'OS1', '--extrinsic-kind', {str(calib)!r}, '--json']); "
            "print([m for m in ('open3d', 'small_gicp', 'viser', 'lidarbench.server') if m in sys.modules])")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert proc.stdout.strip().splitlines()[-1] == "[]", proc.stderr
    assert load_manifest().sensor("OS1").name == "OS1-64"
