"""lidarbench against evo 1.38.1 on files written the way published ones look, read by each tool's own
reader: every statistic within 1e-9 relative (1e-9 absolute for values near zero) and the matched
count exact, for every alignment, pose relation and RPE pair mode.

* UTM-magnitude TUM files (6.7e6 / 4.5e5 m, 4 decimals: 11 significant digits), where the last digits
  of a centimetre error depend on the order of every sum;
* KITTI files with 9-12 significant digit matrices that are not exactly orthonormal (evo scores them as
  they are);
* an EuRoC ground-truth CSV (nanosecond stamps, w-first quaternions) against a TUM estimate.

evo runs as evo_ape / evo_rpe do: its file readers, sync.associate_trajectories, then main_ape.ape /
main_rpe.rpe with the flags our --align stands for."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from evo import main_ape, main_rpe
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.tools import file_interface
from lidarbench.pipeline.evaluation import ApeConfig, RpeConfig, evaluate_ape, evaluate_rpe
from lidarbench.pipeline.trajectory import read_trajectory

RELATIONS = {
    "trans": evo_metrics.PoseRelation.translation_part,
    "rot": evo_metrics.PoseRelation.rotation_angle_deg,
    "full": evo_metrics.PoseRelation.full_transformation,
    "rot_part": evo_metrics.PoseRelation.rotation_part,
    "angle_deg": evo_metrics.PoseRelation.rotation_angle_deg,
    "angle_rad": evo_metrics.PoseRelation.rotation_angle_rad,
    "point_distance": evo_metrics.PoseRelation.point_distance,
}
EVO_ALIGN = {
    "se3": {"align": True},
    "sim3": {"align": True, "correct_scale": True},
    "scale": {"correct_scale": True},
    "origin": {"align_origin": True},
    "none": {},
}
REL, NEAR_ZERO = 1e-9, 1e-9
N = 1200


def assert_parity(ours: dict[str, float], evo: dict[str, float], context: str, magnitude: float = 0.0) -> None:
    """Equal to evo's figures to 1e-9 relative, or to a few float64 steps of coordinates of `magnitude` (m): a pair
    3 m apart at UTM northing 6.7e6 keeps only ~1e-9 m of its relative translation, below which the two
    implementations' summation orders (and numpy versions) may differ."""
    floor = max(NEAR_ZERO, 8 * np.finfo(np.float64).eps * magnitude)
    for key, value in evo.items():
        tol = floor if abs(value) < 1e-6 else max(REL * abs(value), floor)
        assert abs(ours[key] - value) <= tol, f"{context}: {key} ours {ours[key]!r} evo {value!r}"


def _rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """Smoothly varying rotations (yaw turns, small roll/pitch)."""
    yaw = np.cumsum(rng.normal(0, 0.02, n))
    roll = 0.05 * np.sin(np.arange(n) / 40.0)
    pitch = 0.03 * np.cos(np.arange(n) / 55.0)
    cy, sy, cr, sr, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    r = np.empty((n, 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    r[:, 1, 0], r[:, 1, 1], r[:, 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    r[:, 2, 0], r[:, 2, 1], r[:, 2, 2] = -sp, cp * sr, cp * cr
    return r


def _quats_xyzw(r: np.ndarray) -> np.ndarray:
    from lidarbench.pipeline.evaluation.se3 import matrices_to_quaternions

    return matrices_to_quaternions(r)


def _path(n: int, rng: np.random.Generator, origin: np.ndarray) -> np.ndarray:
    heading = np.cumsum(rng.normal(0, 0.03, n))
    step = np.column_stack([np.cos(heading), np.sin(heading), rng.normal(0, 0.05, n)]) * 0.4
    return origin + np.cumsum(step, axis=0)


def _perturb(positions: np.ndarray, rot: np.ndarray, rng: np.random.Generator, scale: float) -> tuple:
    """An estimate: drifting yaw, a scale error, noise, in its own world frame."""
    c, s = np.cos(0.3), np.sin(0.3)
    world = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    centre = positions[0]
    noisy = (positions - centre) * scale + rng.normal(0, 0.03, positions.shape)
    est_p = noisy @ world.T + np.array([12.0, -7.0, 1.5])
    jitter = _rotations(len(rot), rng) @ np.swapaxes(_rotations(len(rot), np.random.default_rng(99)), 1, 2)
    est_r = np.matmul(world, np.matmul(rot, jitter))
    return est_p, est_r


@dataclass(frozen=True)
class Case:
    name: str
    ref: Path
    est: Path
    evo_reader: str  # "tum", "kitti", "euroc+tum"


def _write_tum(path: Path, stamps: np.ndarray, p: np.ndarray, q: np.ndarray, pfmt: str) -> None:
    rows = np.column_stack([stamps, p, q])
    np.savetxt(path, rows, fmt=["%.6f", pfmt, pfmt, pfmt, "%.9f", "%.9f", "%.9f", "%.9f"])


@pytest.fixture(scope="module")
def cases(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Case]:
    d = tmp_path_factory.mktemp("parity")
    rng = np.random.default_rng(11)
    out = {}
    # UTM: northing 6.7e6, easting 4.5e5, as a georeferenced GNSS/INS ground truth
    ref_p = _path(N, rng, np.array([450123.25, 6712345.75, 112.0]))
    ref_r = _rotations(N, rng)
    stamps = 1.7e9 + np.arange(N) * 0.1
    est_p, est_r = _perturb(ref_p, ref_r, rng, 1.02)
    est_p += np.array([450000.0, 6712000.0, 0.0]) - est_p[0] + ref_p[0] - np.array([450000.0, 6712000.0, 0.0])
    jitter = np.clip(rng.normal(0, 0.002, N), -0.004, 0.004)
    keep = np.sort(rng.choice(N, N - 150, replace=False))
    _write_tum(d / "utm_ref.tum", stamps, ref_p, _quats_xyzw(ref_r), "%.4f")
    _write_tum(d / "utm_est.tum", stamps[keep] + jitter[keep], est_p[keep], _quats_xyzw(est_r[keep]), "%.4f")
    out["utm"] = Case("utm", d / "utm_ref.tum", d / "utm_est.tum", "tum")
    # KITTI: 3x4 matrices, ground truth with 12 and estimate with 9 significant digits (not orthonormal)
    kp = _path(N // 2, rng, np.zeros(3))
    kr = _rotations(N // 2, rng)
    ke_p, ke_r = _perturb(kp, kr, rng, 0.97)
    for name, p, r, fmt in (("kitti_ref", kp, kr, "%.12e"), ("kitti_est", ke_p, ke_r, "%.9g")):
        rows = np.concatenate([r, p[:, :, None]], axis=2).reshape(-1, 12)
        np.savetxt(d / f"{name}.txt", rows, fmt=fmt)
    out["kitti"] = Case("kitti", d / "kitti_ref.txt", d / "kitti_est.txt", "kitti")
    # EuRoC ground truth (ns, w-first, 17 columns) against a TUM estimate
    ep = _path(N, rng, np.array([4.0, -2.0, 0.8]))
    er = _rotations(N, rng)
    ns = 1403636579763555584 + np.arange(N, dtype=np.int64) * 5_000_000
    q = _quats_xyzw(er)
    with open(d / "euroc_gt.csv", "w", encoding="utf-8") as f:
        f.write(
            "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
            "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
            "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
            "b_a_RS_S_z [m s^-2]\n"
        )
        for k in range(N):
            vals = [*ep[k], q[k, 3], *q[k, :3], 0.1, -0.2, 0.01, -0.002, 0.02, 0.08, -0.01, 0.1, 0.09]
            f.write(f"{ns[k]}," + ",".join(f"{v:.6f}" for v in vals) + "\n")
    eest_p, eest_r = _perturb(ep, er, rng, 1.0)
    sub = np.arange(0, N, 4)
    _write_tum(d / "euroc_est.tum", ns[sub] / 1e9 + 0.001, eest_p[sub], _quats_xyzw(eest_r[sub]), "%.6f")
    out["euroc"] = Case("euroc", d / "euroc_gt.csv", d / "euroc_est.tum", "euroc+tum")
    return out


def _evo_pair(case: Case) -> tuple:
    if case.evo_reader == "kitti":
        return file_interface.read_kitti_poses_file(str(case.ref)), file_interface.read_kitti_poses_file(str(case.est))
    if case.evo_reader == "tum":
        ref = file_interface.read_tum_trajectory_file(str(case.ref))
    else:
        ref = file_interface.read_euroc_csv_trajectory(str(case.ref))
    est = file_interface.read_tum_trajectory_file(str(case.est))
    return evo_sync.associate_trajectories(ref, est, max_diff=0.01)


def _ours(case: Case) -> tuple:
    return read_trajectory(case.ref).trajectory, read_trajectory(case.est).trajectory


@pytest.mark.parametrize("name", ["utm", "kitti", "euroc"])
@pytest.mark.parametrize("align", list(EVO_ALIGN))
def test_ape_every_alignment_and_relation_equals_evo(cases: dict[str, Case], name: str, align: str) -> None:
    case = cases[name]
    ref, est = _ours(case)
    for relation, evo_relation in RELATIONS.items():
        ours = evaluate_ape(ref, est, ApeConfig(align=align, pose_relation=relation))
        evo_ref, evo_est = _evo_pair(case)
        result = main_ape.ape(evo_ref, evo_est, evo_relation, **EVO_ALIGN[align])
        context = f"{name} {align} {relation}"
        assert ours.matched == evo_ref.num_poses, context
        assert_parity(ours.stats, result.stats, context)


@pytest.mark.parametrize("name", ["utm", "kitti", "euroc"])
@pytest.mark.parametrize(
    ("delta", "unit", "all_pairs"), [(1, "frames", False), (7, "frames", True), (5.0, "m", False), (3.0, "m", True)]
)
def test_rpe_every_pair_mode_and_relation_equals_evo(
    cases: dict[str, Case], name: str, delta: float, unit: str, all_pairs: bool
) -> None:
    case = cases[name]
    ref, est = _ours(case)
    evo_unit = evo_metrics.Unit.frames if unit == "frames" else evo_metrics.Unit.meters
    for align in ("se3", "sim3", "origin") if not all_pairs else ("sim3",):
        for relation, evo_relation in RELATIONS.items():
            config = RpeConfig(align=align, pose_relation=relation, delta=delta, delta_unit=unit, all_pairs=all_pairs)
            ours = evaluate_rpe(ref, est, config)
            evo_ref, evo_est = _evo_pair(case)
            evo_matched = evo_ref.num_poses  # main_rpe.rpe reduces the trajectories to the pairs' ends
            result = main_rpe.rpe(
                evo_ref,
                evo_est,
                evo_relation,
                delta=delta,
                delta_unit=evo_unit,
                all_pairs=all_pairs,
                **EVO_ALIGN[align],
            )
            context = f"{name} {align} {relation} delta {delta} {unit} all_pairs={all_pairs}"
            assert ours.matched == evo_matched, context
            assert ours.pairs == len(result.np_arrays["error_array"]), context
            assert_parity(ours.stats, result.stats, context, float(np.abs(ref.positions).max()))


def test_kitti_matrices_are_scored_as_they_are_and_repair_is_explicit(cases: dict[str, Case]) -> None:
    case = cases["kitti"]
    est_file = read_trajectory(case.est)
    raw = np.loadtxt(case.est).reshape(-1, 3, 4)[:, :, :3]
    assert np.array_equal(est_file.trajectory.rotations, raw)
    repaired = read_trajectory(case.est, repair_rotations=True)
    assert any("nearest rotations" in w and "differ from evo" in w for w in repaired.warnings)
    ref = read_trajectory(case.ref).trajectory
    config = RpeConfig(align="se3", pose_relation="rot")
    as_is = evaluate_rpe(ref, est_file.trajectory, config).stats["rmse"]
    fixed = evaluate_rpe(ref, repaired.trajectory, config).stats["rmse"]
    assert as_is != fixed


def test_origin_alignment_at_utm_scale_keeps_evos_rounding_at_the_first_pose(cases: dict[str, Case]) -> None:
    ref, est = _ours(cases["utm"])
    ours = evaluate_ape(ref, est, ApeConfig(align="origin"))
    evo_ref, evo_est = _evo_pair(cases["utm"])
    evo = main_ape.ape(evo_ref, evo_est, RELATIONS["trans"], align_origin=True)
    first = evo.np_arrays["error_array"][0]
    assert ours.errors[0] == pytest.approx(first, abs=1e-12)
