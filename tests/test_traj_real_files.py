"""Every shipped TIERS ground-truth file reads with the right format, pose count and stamp unit."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.diagnostics import Severity
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.trajectory import parse_trajectory, read_trajectory

GT_FILES = [f for s in load_manifest().sequences for f in s.ground_truth.files]


def _expected_unit(path: str) -> str:
    # 9 shipped files carry seconds; the OptiTrack CSVs and the two forest TUM files nanoseconds.
    name = path.rsplit("/", 1)[-1]
    return "ns" if name.startswith("GT_opti") or name.endswith("_optitrack.csv") or "fastlio" in name else "s"


def test_every_shipped_file_is_covered():
    assert len(GT_FILES) == 17
    assert {f.format for f in GT_FILES} == {"tum", "tiers_csv", "fastlio_csv"}


@pytest.mark.parametrize("gt", GT_FILES, ids=lambda f: f.path.rsplit("/", 1)[-1])
def test_shipped_file_reads_with_detected_format(gt):
    tf = read_trajectory(load_manifest().resolve(gt.path))
    assert tf.detected
    assert tf.format == gt.format
    assert len(tf.trajectory) == gt.poses
    assert tf.time_unit == _expected_unit(gt.path)
    assert all(f.severity is Severity.WARNING for f in tf.findings)
    traj = tf.trajectory
    assert traj.has_stamps
    assert np.all(np.diff(traj.stamps) >= 0)
    norms = np.linalg.norm(traj.quaternions, axis=1)
    # kept as read within 1e-5 of unit norm (evo normalises only when it forms the matrix)
    np.testing.assert_allclose(norms, 1.0, atol=1e-5)
    # Stamps end up in seconds: epoch ~1.6e9 s, FAST-LIO since sensor start ~1e3 s.
    assert 1e3 < traj.stamps[0] < 2e9
    assert 1.0 < traj.duration < 1000.0


@pytest.mark.parametrize("engine", ["numpy", "pandas"])
@pytest.mark.parametrize("gt", GT_FILES, ids=lambda f: f.path.rsplit("/", 1)[-1])
def test_vectorised_parsers_agree_with_the_line_parser(gt, engine):
    data = load_manifest().resolve(gt.path).read_bytes()
    fast = parse_trajectory(data, gt.path, engine=engine)
    slow = parse_trajectory(data, gt.path, engine="python")
    assert fast.trajectory.meta["parser"] == engine  # the clean files never need the slow pass
    assert slow.trajectory.meta["parser"] == "python"
    np.testing.assert_array_equal(fast.trajectory.stamps, slow.trajectory.stamps)
    np.testing.assert_array_equal(fast.trajectory.positions, slow.trajectory.positions)
    np.testing.assert_array_equal(fast.trajectory.quaternions, slow.trajectory.quaternions)
    assert fast.findings == slow.findings


def test_nanosecond_stamps_keep_full_precision():
    path = load_manifest().resolve("data/tiers/ground_truth/indoor01_optitrack.csv")
    tf = read_trajectory(path)
    first_ns = int(path.read_text().split(",", 1)[0])
    assert first_ns == 1645961844820816858
    assert tf.trajectory.stamps[0] == pytest.approx(1645961844.820816858, abs=3e-7)
    assert any("nanoseconds (19-digit, epoch time)" in f.message for f in tf.findings)


def test_fastlio_stamps_are_reported_as_time_since_start():
    tf = read_trajectory(load_manifest().resolve("data/tiers/ground_truth/indoor04_fastlio_os128.csv"))
    assert tf.format == "fastlio_csv" and tf.time_unit == "ns"
    assert tf.trajectory.stamps[0] == pytest.approx(5025.404517951, abs=1e-9)
    notes = [f.message for f in tf.findings]
    assert (
        "stamps read as nanoseconds (13-digit, time since sensor start, not epoch time) and converted to seconds"
        in notes
    )


def test_tum_file_with_nanosecond_stamps():
    tf = read_trajectory(load_manifest().resolve("data/tiers/ground_truth/GT_opti_forest01.csv"))
    assert tf.format == "tum" and tf.time_unit == "ns"
    assert tf.trajectory.stamps[0] == pytest.approx(1644354895.748297147, abs=3e-7)
    assert any("the format specifies seconds" in f.message for f in tf.findings)


def test_tiers_csv_quaternion_columns_are_used():
    # forest01_optitrack.csv holds the poses of GT_opti_forest02.csv (the dataset swapped the names).
    csv = read_trajectory(load_manifest().resolve("data/tiers/ground_truth/forest01_optitrack.csv")).trajectory
    tum = read_trajectory(load_manifest().resolve("data/tiers/ground_truth/GT_opti_forest02.csv")).trajectory
    np.testing.assert_array_equal(csv.stamps, tum.stamps)
    np.testing.assert_allclose(csv.positions, tum.positions, atol=1e-8)
    np.testing.assert_allclose(csv.quaternions, tum.quaternions, atol=1e-8)


def test_road03_is_position_only_with_a_warning():
    tf = read_trajectory(load_manifest().resolve("data/tiers/ground_truth/GT_road03.csv"))
    assert len(tf.trajectory) == 1461
    assert not tf.trajectory.has_orientation
    messages = [f.message for f in tf.findings]
    assert any(
        m.startswith("orientation unusable: 1461 of 1461 orientations are not valid rotations") and "position-only" in m
        for m in messages
    )
    # positions are kept as in the file
    first = [float(v) for v in load_manifest().resolve("data/tiers/ground_truth/GT_road03.csv").read_text().split()[:4]]
    np.testing.assert_array_equal(tf.trajectory.positions[0], first[1:4])
    assert tf.trajectory.stamps[0] == first[0]


def test_indoor06_duplicates_are_counted_not_listed():
    tf = read_trajectory(load_manifest().resolve("data/tiers/ground_truth/GT_indoor06.csv"))
    assert len(tf.trajectory) == 14872  # kept, as evo keeps them
    dup = [f for f in tf.findings if "repeats the stamp" in f.message]
    assert [f.line for f in dup] == [2, 4, 5, 7, 9]
    assert dup[0].message == "stamp 1654618298.56 s repeats the stamp on line 1"
    summary = [f for f in tf.findings if f.message.startswith("duplicate stamps")]
    assert len(summary) == 1
    assert summary[0].message == (
        "duplicate stamps (all poses kept, as evo does): 8445 in total, on lines 2, 4, 5, 7, 9 and 8440 more"
    )
    assert len(tf.findings) == 6


@pytest.mark.parametrize(("policy", "expected"), [("first", 14872 - 8445), ("mean", 14872 - 8445)])
def test_indoor06_duplicate_policies(policy, expected):
    path = load_manifest().resolve("data/tiers/ground_truth/GT_indoor06.csv")
    kept = read_trajectory(path).trajectory
    tf = read_trajectory(path, duplicates=policy)
    traj = tf.trajectory
    assert len(traj) == expected
    assert np.all(np.diff(traj.stamps) > 0)
    np.testing.assert_allclose(np.linalg.norm(traj.quaternions, axis=1), 1.0, atol=1e-5)
    if policy == "first":
        np.testing.assert_array_equal(traj.positions[:2], kept.positions[[0, 2]])
    else:
        np.testing.assert_allclose(traj.positions[0], kept.positions[:2].mean(axis=0), atol=1e-15)
        np.testing.assert_allclose(traj.positions[1], kept.positions[2:5].mean(axis=0), atol=1e-15)
