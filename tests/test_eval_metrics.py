"""The parts evo has no counterpart for (KITTI segments, points score, diverged rule, extrinsic,
coverage, position-only refusal, JSON summary), checked against values worked out by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest
from lidarbench.pipeline.evaluation import (
    ApeConfig,
    DivergedRule,
    EvaluationError,
    RpeConfig,
    apply_extrinsic,
    evaluate_ape,
    evaluate_rpe,
)
from lidarbench.pipeline.evaluation.alignment import AlignmentError, umeyama
from lidarbench.pipeline.evaluation.kitti import kitti_segment_errors
from lidarbench.pipeline.evaluation.points import points_score
from lidarbench.pipeline.evaluation.se3 import matrices_to_quaternions, quaternions_to_matrices, rotation_angles
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.trajectory import read_trajectory
from lidarbench.pipeline.trajectory.core import Trajectory
from repo import REPO_ROOT


def _yaw(angles: np.ndarray) -> np.ndarray:
    c, s = np.cos(angles), np.sin(angles)
    r = np.zeros((len(angles), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def _line(n: int = 2001, step: float = 1.0) -> Trajectory:
    """Straight 2 km drive along x at 1 m per pose (10 Hz)."""
    p = np.zeros((n, 3))
    p[:, 0] = np.arange(n) * step
    return Trajectory(np.arange(n) * 0.1, p, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))


def _curve(n: int) -> Trajectory:
    """A planar S-curve (not collinear, so Umeyama alignment is defined)."""
    t = np.arange(n) * 0.1
    p = np.column_stack([t, np.sin(t / 3.0), 0.01 * np.cos(t)])
    return Trajectory(t, p, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))


def _kitti_expected(per_length: dict[float, tuple[float, float, int]], error_per_metre: float) -> float:
    """The devkit ends a segment at the first pose *beyond* L (here L + 1 m) but divides by L."""
    total = sum(n * error_per_metre * (length + 1.0) / length for length, (_, _, n) in per_length.items())
    return total / sum(n for _, _, n in per_length.values())


def test_quaternion_matrix_round_trip_and_angles() -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(1000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    r = quaternions_to_matrices(q)
    np.testing.assert_allclose(np.matmul(r, np.swapaxes(r, 1, 2)), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    back = matrices_to_quaternions(r)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", back, q)), 1.0, atol=1e-12)
    angles = np.array([0.0, 1e-9, 0.3, np.pi - 1e-7, np.pi])
    np.testing.assert_allclose(rotation_angles(_yaw(angles)), angles, rtol=1e-9, atol=1e-15)


def test_kitti_segments_of_a_scale_drift() -> None:
    ref = _line()
    est = Trajectory(ref.stamps, ref.positions * 1.02, ref.quaternions)
    r = evaluate_ape(ref, est, ApeConfig(align="none", kitti=True)).kitti
    assert r is not None
    assert r.translation_percent == pytest.approx(100 * _kitti_expected(r.per_length, 0.02), rel=1e-9)
    assert 2.0 < r.translation_percent < 2.011
    assert r.rotation_deg_per_100m == pytest.approx(0.0, abs=1e-9)
    assert sorted(r.per_length) == [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0]
    # a segment from every 10th pose whose end (path > start + L) still exists
    assert r.per_length[800.0][2] == len(range(0, 2001 - 801, 10))


def test_kitti_segments_of_a_heading_drift() -> None:
    """A constant heading error growth of 0.5 deg per 100 m shows as 0.5 deg/100 m."""
    ref = _line()
    rate = np.deg2rad(0.5) / 100.0  # rad per metre
    quats = matrices_to_quaternions(_yaw(ref.positions[:, 0] * rate))
    est = Trajectory(ref.stamps, ref.positions, quats)
    r = kitti_segment_errors(ref.positions, quaternions_to_matrices(ref.quaternions), est.positions,
                             quaternions_to_matrices(est.quaternions))
    assert r is not None
    assert r.rotation_deg_per_100m == pytest.approx(100 * _kitti_expected(r.per_length, 0.005), rel=1e-9)


def test_kitti_needs_100_m() -> None:
    ref = _curve(50)
    res = evaluate_ape(ref, ref, ApeConfig(kitti=True))
    assert res.kitti is None and any("shorter than 100 m" in w for w in res.warnings)


def test_points_score_bands() -> None:
    """Hilti 2023 bands, strict: exactly 1 cm is not "< 1 cm"."""
    errors = np.array([0.001, 0.005, 0.01, 0.02, 0.05, 0.08, 0.2, 0.4, 0.5])
    s = points_score(errors)
    assert s.points == 20 + 10 + 6 + 6 + 5 + 3 + 1 + 0 + 0
    assert s.max_points == 20 * 9 and s.score_percent == pytest.approx(100 * 51 / 180)
    assert points_score(np.linspace(0, 1, 1001), checkpoints=11).checkpoints == 11
    custom = points_score(errors, bands=((0.1, 1),))
    assert custom.points == 6 and custom.max_points == 9


def test_diverged_rule_coverage_and_bound() -> None:
    ref = _line(1001)
    half = ref.subset(np.arange(400))
    res = evaluate_ape(ref, half, ApeConfig(align="none"))
    assert res.coverage == pytest.approx(399 / 1000)
    assert res.diverged and "coverage 39.9% < 50%" in res.diverged_reason
    far = Trajectory(ref.stamps, ref.positions + [0.0, 6.0, 0.0], ref.quaternions)
    res = evaluate_ape(ref, far, ApeConfig(align="none"))
    assert res.diverged and "RMSE 6.000 m > 5 m" in res.diverged_reason
    lenient = ApeConfig(align="none", diverged_rule=DivergedRule(min_coverage=None, max_rmse=10.0))
    assert not evaluate_ape(ref, far, lenient).diverged
    assert not evaluate_ape(ref, half, lenient).diverged


def test_extrinsic_turns_sensor_poses_into_base_link_poses() -> None:
    """A sensor mounted with the manifest's OS1 extrinsic: its poses are T_wb @ E; with the
    extrinsic applied the estimate coincides with the base_link reference, without alignment."""
    rng = np.random.default_rng(4)
    n = 300
    base_rot = _yaw(np.cumsum(rng.normal(0, 0.05, n)))
    base = Trajectory(np.arange(n) * 0.1, np.cumsum(rng.normal(0, 0.3, (n, 3)), axis=0),
                      matrices_to_quaternions(base_rot))
    e = load_manifest().extrinsic("OS1").matrix()  # p_base = E @ p_sensor
    sensor_rot = np.matmul(base_rot, e[:3, :3])
    sensor_pos = base.positions + np.einsum("nij,j->ni", base_rot, e[:3, 3])
    sensor = Trajectory(base.stamps, sensor_pos, matrices_to_quaternions(sensor_rot))
    without = evaluate_ape(base, sensor, ApeConfig(align="none"))
    assert without.stats["rmse"] == pytest.approx(np.linalg.norm(e[:3, 3]), rel=1e-9)
    for relation in ("trans", "rot", "full"):
        res = evaluate_ape(base, sensor, ApeConfig(align="none", pose_relation=relation, extrinsic=e))
        assert res.stats["max"] < 1e-9, relation
    back = apply_extrinsic(sensor, e)
    np.testing.assert_allclose(back.positions, base.positions, atol=1e-12)


def test_position_only_refuses_rotation_metrics_clearly() -> None:
    road03 = read_trajectory(REPO_ROOT / "data/tiers/ground_truth/GT_road03.csv").trajectory
    assert not road03.has_orientation
    est = Trajectory(road03.stamps, road03.positions + 0.1, road03.quaternions, False)
    res = evaluate_ape(road03, est, ApeConfig(align="none"))
    assert res.stats["rmse"] == pytest.approx(np.sqrt(0.03), rel=1e-9)
    assert any("position-only" in w for w in res.warnings)
    for relation in ("rot", "full"):
        with pytest.raises(EvaluationError, match="reference has no usable orientation .*use --pose-relation trans"):
            evaluate_ape(road03, est, ApeConfig(pose_relation=relation))
    with pytest.raises(EvaluationError, match="lever arm"):
        evaluate_ape(road03, est, ApeConfig(extrinsic=load_manifest().extrinsic("OS1").matrix()))
    origin = evaluate_ape(road03, est, ApeConfig(align="origin"))
    assert origin.stats["max"] < 1e-12 and any("translation only" in w for w in origin.warnings)


def test_degenerate_and_short_alignment_errors() -> None:
    ref = _line(10)
    with pytest.raises(AlignmentError, match="degenerate"):
        umeyama(ref.positions, ref.positions, with_scale=False)
    with pytest.raises(EvaluationError, match="at least 2"):
        evaluate_ape(ref, ref, ApeConfig(align="se3", n_to_align=1))


def test_n_to_align_fits_on_the_first_poses_only() -> None:
    ref = _curve(1001)
    p = ref.positions.copy()
    p[500:, 1] += 1.0  # the second half is off by 1 m
    est = Trajectory(ref.stamps, p, ref.quaternions)
    res = evaluate_ape(ref, est, ApeConfig(align="se3", n_to_align=400))
    assert res.alignment.poses_used == 400
    assert res.errors[:500].max() < 1e-9 and res.errors[500:].min() == pytest.approx(1.0)


def test_rpe_delta_validation() -> None:
    ref = _curve(200)
    with pytest.raises(EvaluationError, match="positive integer"):
        evaluate_rpe(ref, ref, RpeConfig(delta=1.5, delta_unit="frames"))
    with pytest.raises(EvaluationError, match="no pose pairs"):
        evaluate_rpe(ref, ref, RpeConfig(delta=100.0, delta_unit="m"))
    res = evaluate_rpe(ref, ref, RpeConfig(delta=5.0, delta_unit="m"))
    assert res.pairs == int(ref.path_length() // 5.0) and res.stats["max"] < 1e-12


def test_to_dict_is_json_ready_and_arrays_on_request() -> None:
    ref = _curve(200)
    rng = np.random.default_rng(1)
    est = Trajectory(ref.stamps, ref.positions + rng.normal(0, 0.01, (200, 3)), ref.quaternions)
    summary = evaluate_ape(ref, est).to_dict()
    text = json.dumps(summary)
    for key in ("rmse", "mean", "median", "std", "min", "max", "sse", "matched", "coverage", "warnings",
                "alignment_matrix", "scale", "diverged", "diverged_reason", "points"):
        assert key in summary
    assert "errors" not in summary and len(text) < 5000
    full = evaluate_ape(ref, est).to_dict(arrays=True)
    assert len(full["errors"]) == 200 and len(json.loads(json.dumps(full))["est_positions"]) == 200
    rpe = evaluate_rpe(ref, est, RpeConfig(delta=10)).to_dict(arrays=True)
    assert rpe["pairs"] == len(rpe["errors"]) == 19


def test_fixed_body_frame_offset_is_reported_with_the_matching_sensor_or_the_generic_fix() -> None:
    from lidarbench.pipeline.evaluation import ApeConfig, evaluate_ape
    from lidarbench.pipeline.evaluation.se3 import matrices_to_quaternions, quaternions_to_matrices

    ref = _curve(400)
    rot = quaternions_to_matrices(ref.quaternions)
    for offset, expected in ((_yaw(np.array([np.pi / 4]))[0], "--extrinsic OS0"), (_yaw(np.array([1.0]))[0], "SENSOR")):
        turned = Trajectory(ref.stamps, ref.positions, matrices_to_quaternions(rot @ offset))
        warnings = evaluate_ape(ref, turned, ApeConfig()).warnings
        hits = [w for w in warnings if "fixed" in w]
        assert len(hits) == 1 and hits[0].endswith(expected if expected != "SENSOR" else "computed from)"), hits
    assert not [w for w in evaluate_ape(ref, ref, ApeConfig()).warnings if "fixed" in w]
