"""The shared dataset layer of pipeline/: the one extrinsics reader on every schema it accepts, and SequenceDir on a
twin run folder and on a real sequence's folder with a bag, jobs and calibrations."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import SHORT_TWIN
from lidarbench.pipeline.benchmark.policy import NotScorable, UnknownSequence, benchmark, benchmark_in
from lidarbench.pipeline.calibration.extrinsics import (
    ExtrinsicsError,
    load_extrinsics,
    manifest_set,
    read_extrinsics,
    read_sequence_extrinsics,
)
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.sequence import DataDir, SequenceDir, twin_run_beside

MANIFEST = load_manifest()


def _write(path: Path, doc: object) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc), encoding="utf-8")
    return path


def test_manifest_sets_are_keyed_by_sensor_key():
    published, nominal = manifest_set(MANIFEST), load_extrinsics("nominal", MANIFEST)
    assert list(published) == ["OS0", "OS1", "Velo", "Avia", "Hori"] and published.source == "published"
    assert np.allclose(published["OS0"], MANIFEST.extrinsic("OS0-128").matrix())
    assert np.allclose(published.matrix(MANIFEST, "OS0-128"), published["OS0"])  # a name resolves at the edge
    assert set(nominal) == set(published) and not np.allclose(nominal["OS1"], published["OS1"])
    with pytest.raises(ExtrinsicsError, match="calibrated"):
        manifest_set(MANIFEST, "calibrated")


def test_a_partial_calibration_json_is_completed_and_says_which(tmp_path):
    moved = MANIFEST.extrinsic("Avia").matrix()
    moved[:3, 3] += 0.05
    path = _write(tmp_path / "calibration.json",
                  {"reference": "OS0-128", "sensors": [{"sensor": "Avia", "matrix": moved.tolist()}]})
    read = read_extrinsics(path, MANIFEST)
    assert set(read) == {"Avia"} and read.reference == "OS0" and not read.filled
    drawn = read_sequence_extrinsics(path, MANIFEST)
    assert np.allclose(drawn["Avia"], moved)
    assert drawn.filled == ("OS0", "OS1", "Velo", "Hori")
    assert np.allclose(drawn["OS0"], MANIFEST.extrinsic("OS0").matrix())  # never identity (45 deg off)
    assert "OS0, OS1, Velo, Hori" in drawn.note()
    with pytest.raises(ExtrinsicsError, match=r"calibration.json has no extrinsic for OS1-64 \(OS1\)"):
        read.matrix(MANIFEST, "OS1")


def test_a_twin_extrinsics_json_keyed_by_sensor(tmp_path):
    path = _write(tmp_path / "twin.extrinsics.json", {"kind": "perturbed", "sensors": {
        "OS1": {"sensor": "OS1-64", "translation": [0, 1, 0], "quaternion_xyzw": [0, 0, 0, 1]},
        "Hori": {"matrix": np.eye(4).tolist()}}})
    read = read_extrinsics(path, MANIFEST)
    assert set(read) == {"OS1", "Hori"} and read.meta["kind"] == "perturbed"
    assert np.allclose(read["OS1"][:3, 3], [0, 1, 0]) and np.allclose(read["Hori"], np.eye(4))


@pytest.mark.parametrize(("content", "problem"), [
    ("[1, 2", r"bad.json:1:\d+: invalid JSON"),
    ('{"extrinsics": []}', "expected an object with a 'sensors' list or object"),
    ('{"sensors": [{"sensor": "OS9", "matrix": []}]}', r"sensors\[0\]: unknown sensor 'OS9'"),
    ('{"sensors": [{"sensor": "Avia"}]}', r"sensors\[0\] \(Avia\): needs 'matrix' or 'translation'"),
    ('{"sensors": [{"sensor": "Avia", "matrix": [[2, 0, 0, 0]]}]}', r"\(Avia\): the matrix is not a finite 4x4"),
    ('{"sensors": {"Velo": {"matrix": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}}', "not a rigid transform"),
    ('{"sensors": {"Velo": {"translation": [0, 0], "quaternion_xyzw": [0, 0, 0, 1]}}}', "translation must be 3"),
    ('{"sensors": [7]}', r"sensors\[0\]: expected an object, got int"),
])
def test_a_bad_file_is_a_clear_error_naming_file_and_problem(tmp_path, content, problem):
    path = _write(tmp_path / "bad.json", content)
    with pytest.raises(ExtrinsicsError, match=problem) as info:
        read_extrinsics(path, MANIFEST)
    assert str(path) in str(info.value)
    with pytest.raises(ExtrinsicsError, match="missing.json: cannot read"):
        read_extrinsics(tmp_path / "missing.json", MANIFEST)


def test_calibration_result_writes_what_the_reader_reads(tmp_path):
    from lidarbench.pipeline.calibration import CalibrationResult, SensorCalibration
    from lidarbench.pipeline.calibration.residuals import Residuals
    from lidarbench.pipeline.calibration.result import difference

    e = MANIFEST.extrinsic("Velo").matrix()
    sensor = SensorCalibration("VLP-16", "velo_sensor", e, e, Residuals(0.01, 0.9, 10), Residuals(0.02, 0.8, 10),
                               difference(e, e), [1.0])
    json_path, _ = CalibrationResult(sensors=[sensor]).write(tmp_path, MANIFEST)
    read = read_extrinsics(json_path, MANIFEST)
    assert set(read) == {"Velo", "OS0"} and read.reference == "OS0"
    assert read.details["Velo"]["residuals"]["median_point_to_plane_m"] == 0.01


def test_sequence_dir_on_a_twin_run_folder(tmp_path, place_twin):
    run = place_twin(SHORT_TWIN, tmp_path / "sequences" / "Twin-Lab")
    folder = SequenceDir(tmp_path / "sequences" / "Twin-Lab")
    twin = folder.twin()
    assert twin is not None and twin.bag == run.bag and twin.truth == run.trajectory and twin.mesh == run.mesh
    assert twin.sensors == ["OS0", "OS1", "Velo", "Avia"] and twin_run_beside(run.bag) == twin
    assert folder.bags() == [Path(run.bag.name)] and folder.bag() == run.bag
    assert folder.maps() == [] and folder.ground_truth() == []  # the mesh and the twin truth are not those
    assert folder.extrinsics_files() == [Path(run.extrinsics.name)]
    scan = DataDir(tmp_path).twins(MANIFEST)
    assert [t.name for t in scan.twins] == ["Twin-Lab"] and not scan.ignored
    bench = benchmark_in(MANIFEST, tmp_path, "twin-lab")
    assert bench.twin and bench.ground_truth.path == run.trajectory
    assert bench.ground_truth.label == f"sequences/Twin-Lab/{run.trajectory.name}"
    assert set(bench.extrinsics) == {"OS0", "OS1", "Velo", "Avia"}
    assert np.allclose(bench.extrinsic(MANIFEST, "OS1-64", "sensor"), twin.extrinsic_set(MANIFEST)["OS1"])
    assert bench.extrinsic(MANIFEST, "OS1", "base_link") is None
    with pytest.raises(ExtrinsicsError, match="the digital twin Twin-Lab has no Hori"):
        bench.extrinsic(MANIFEST, "Horizon", "sensor")
    # a run whose files are not all there is no twin (a simulation still writing, or a copy gone wrong)
    run.mesh.unlink()
    assert SequenceDir(folder.path).twin() is None
    assert "names files that are missing" in DataDir(tmp_path).twins(MANIFEST).ignored[0]


def test_sequence_dir_on_a_real_sequence_with_a_bag(tmp_path):
    root = tmp_path / "sequences" / "Indoor06"
    bag = _write(root / "indoor06.bag", "#ROSBAG V2.0\n")
    ros2 = root / "ros2" / "indoor06_ros2"
    _write(ros2 / "metadata.yaml", "rosbag2_bagfile_information: {}\n")
    _write(ros2 / "indoor06_ros2_0.db3", "")
    old_map, new_map = _write(root / "jobs" / "1" / "map.pcd", "x"), _write(root / "jobs" / "2" / "map.ply", "x")
    _write(root / "jobs" / "2" / "cloud.pcd", "x")
    _write(root / "jobs" / "3" / "scans" / "scan_000.pcd", "x")
    gt = _write(root / "jobs" / "2" / "groundtruth.tum", "0 0 0 0 0 0 0 1\n")
    _write(root / "jobs" / "2" / "odometry.tum", "0 0 0 0 0 0 0 1\n")
    calib = _write(root / "jobs" / "4" / "calibration.json", "{}")
    _write(root / "jobs" / "4" / "calibration.urdf", "<robot/>")
    os.utime(old_map, (1, 1))
    os.utime(bag, (1, 1))
    folder = SequenceDir(root)
    assert folder.bags() == [Path("indoor06.bag"), Path("ros2/indoor06_ros2")]  # the .db3 is part of its bag
    assert folder.bag() == ros2  # the newest
    assert folder.maps() == [Path("jobs/1/map.pcd"), Path("jobs/2/cloud.pcd"), Path("jobs/2/map.ply")]
    assert folder.map() == new_map  # the newest named like a map; a scans/ folder holds no map
    assert folder.ground_truth() == [Path("jobs/2/groundtruth.tum")] and folder.generated_ground_truth() == gt
    assert folder.calibration() == calib and len(folder.calibrations()) == 2 and folder.twin() is None
    assert DataDir(tmp_path).folder("indoor06") == folder
    bench = benchmark_in(MANIFEST, tmp_path, "Indoor06")  # scored against the manifest, not the job's file
    assert not bench.twin and bench.ground_truth.label == MANIFEST.sequence("Indoor06").ground_truth.files[0].path
    assert np.allclose(bench.extrinsic(MANIFEST, "OS0", "sensor"), MANIFEST.extrinsic("OS0").matrix())
    with pytest.raises(NotScorable, match="Forest03 has no ground truth"):
        benchmark(MANIFEST, "Forest03", None)
    with pytest.raises(UnknownSequence, match="unknown sequence 'Nowhere'"):
        benchmark_in(MANIFEST, tmp_path, "Nowhere")
