"""Calibration end to end on a digital-twin bag made with known extrinsics (issue 5's target)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.calibration import CalibrationConfig, load_extrinsics
from lidarbench.pipeline.calibration.overlay import overlay
from lidarbench.pipeline.calibration.result import difference
from lidarbench.pipeline.calibration.run import calibrate_bag
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.twin import SceneConfig, SimConfig, simulate
from scipy.spatial.transform import Rotation

pytestmark = pytest.mark.slow
LIDARS = ("OS1-64", "VLP-16", "Avia", "Horizon")


@pytest.fixture(scope="module")
def twin(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("twin")
    config = SimConfig(scene=SceneConfig("indoor_lab", seed=4), duration_s=8.0, seed=4, resolution="512x10",
                       ouster_images=False, mocap=False)
    return simulate(config, out)


@pytest.fixture(scope="module")
def perturbed(twin, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    """The twin's true extrinsics, each moved by 10 cm and turned by 3 degrees in a random direction."""
    truth = load_extrinsics(twin.extrinsics, load_manifest())
    rng = np.random.default_rng(11)
    entries = []
    for name, m in truth.items():
        shift = rng.normal(size=3)
        axis = rng.normal(size=3)
        shift *= 0.10 / np.linalg.norm(shift)
        axis *= np.radians(3.0) / np.linalg.norm(axis)
        moved = m.copy()
        moved[:3, :3] = Rotation.from_rotvec(axis).as_matrix() @ m[:3, :3]
        moved[:3, 3] += shift
        entries.append({"sensor": name, "matrix": moved.tolist()})
    path = tmp_path_factory.mktemp("initial") / "perturbed.json"
    path.write_text(json.dumps({"sensors": entries}))
    return path, truth


def test_every_lidar_recovered_to_1cm_and_0_1deg(twin, perturbed) -> None:
    initial, truth = perturbed
    config = CalibrationConfig(initial=initial, moments=3, min_moment_gap_s=0.5)
    result, warnings = calibrate_bag(twin.bag, config)
    assert [s.sensor for s in result.sensors] == list(LIDARS)
    for s in result.sensors:
        start = difference(s.initial, truth.matrix(load_manifest(), s.sensor))
        assert start.translation_cm > 9.9 and start.rotation_deg > 2.9
        final = difference(s.extrinsic, truth.matrix(load_manifest(), s.sensor))
        assert final.translation_cm <= 1.0, (s.sensor, final)
        assert final.rotation_deg <= 0.1, (s.sensor, final)
        assert s.residuals.median_point_to_plane_m < s.residuals_initial.median_point_to_plane_m
        assert s.residuals.overlap_fraction > 0.8
    assert all("still" not in w or "only" in w for w in warnings)


def test_cli_writes_json_and_urdf_that_read_back(twin, perturbed, tmp_path: Path) -> None:
    initial, truth = perturbed
    out = tmp_path / "calib"
    proc = subprocess.run(
        [sys.executable, "-m", "lidarbench", "calibrate", str(twin.bag), "--sensors", "Avia", "--initial",
         str(initial), "--out", str(out), "--json"], capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["sensors"][0]["sensor"] == "Avia"
    assert set(report["sensors"][0]["vs_published"]) == {"translation_cm", "rotation_deg"}
    calibrated = load_extrinsics(out / "calibration.json", load_manifest())
    assert difference(calibrated["Avia"], truth["Avia"]).translation_cm <= 1.0
    urdf = (out / "calibration.urdf").read_text()
    assert '<joint name="base_link_to_avia_frame" type="fixed">' in urdf
    # The calibration keeps its reference: the OS0 is the published one, which defines base_link.
    assert calibrated.keys() == {"Avia", "OS0"} and calibrated.reference == "OS0" and not calibrated.filled
    assert np.allclose(calibrated["OS0"], load_manifest().extrinsic("OS0").matrix())
    assert '<joint name="base_link_to_os0_sensor" type="fixed">' in urdf


def test_overlay_puts_every_lidar_in_base_link(twin) -> None:
    extrinsics = load_extrinsics(twin.extrinsics, load_manifest())
    with open_bag(twin.bag) as bag:
        clouds = overlay(bag, bag.start + 0.5, extrinsics, max_points=50_000)
    names = [c.sensor for c in clouds]
    assert set(names) == {"OS0-128", *LIDARS}
    assert len({c.colour for c in clouds}) == len(clouds)
    centroids = np.array([np.median(c.points, axis=0) for c in clouds])
    assert all(c.points.dtype == np.float32 and len(c.points) <= 50_000 for c in clouds)
    assert np.ptp(centroids[:, 2]) < 3.0


def test_bad_inputs_name_the_file(tmp_path: Path) -> None:
    not_a_bag = tmp_path / "notes.bag"
    not_a_bag.write_text("hello")
    proc = subprocess.run([sys.executable, "-m", "lidarbench", "calibrate", str(not_a_bag), "--out", str(tmp_path)],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2 and "notes.bag" in proc.stderr and "Traceback" not in proc.stderr
    bad_initial = tmp_path / "initial.json"
    bad_initial.write_text('{"sensors": [{"sensor": "Avia", "matrix": [[2, 0, 0, 0]]}]}')
    with pytest.raises(ValueError, match="initial.json"):
        load_extrinsics(bad_initial, load_manifest())
