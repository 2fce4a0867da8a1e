"""Sequential NDT localisation on a synthetic trajectory: accuracy, poor matches flagged (never a
silent jump), independent per-scan guesses, cancellation through Progress."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from lidarbench.pipeline.errors import ConfigError
from lidarbench.pipeline.geometry import ypr_matrix
from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig
from lidarbench.pipeline.ndt import NdtConfig, NdtMap, localize_each, localize_sequence
from lidarbench.pipeline.progress import Cancelled, Progress
from ndt_synthetic import LidarPattern, SyntheticScene, default_viewpoints, trajectory
from scipy.spatial.transform import Rotation

SCAN = LidarPattern(rings=64, columns=1024)


@pytest.fixture(scope="module")
def scene() -> SyntheticScene:
    return SyntheticScene()


@pytest.fixture(scope="module")
def ndt_map(scene) -> NdtMap:
    return NdtMap.build(scene.map_points(default_viewpoints(), SCAN, voxel=0.05))


@pytest.fixture(scope="module")
def run(scene):
    stamps, poses = trajectory(25)
    rng = np.random.default_rng(4)
    scans = [(float(s), scene.scan(p, SCAN, range_noise=0.01, rng=rng)) for s, p in zip(stamps, poses, strict=True)]
    return stamps, poses, scans


def errors(estimated: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    et = np.linalg.norm(estimated[:, :3, 3] - truth[:, :3, 3], axis=1)
    rel = Rotation.from_matrix(estimated[:, :3, :3]).inv() * Rotation.from_matrix(truth[:, :3, :3])
    er = np.degrees(np.linalg.norm(rel.as_rotvec(), axis=1))
    return float(np.sqrt(np.mean(et**2))), float(np.sqrt(np.mean(er**2)))


def test_sequence_meets_1cm_and_0_2deg(ndt_map, run):
    stamps, poses, scans = run
    start = poses[0].copy()
    start[:3, 3] += [0.15, -0.1, 0.05]  # a rough initial pose, as from GNSS
    res = localize_sequence(ndt_map, scans, start, NdtConfig())
    assert len(res) == len(scans) and np.array_equal(res.stamps, stamps)
    t_rmse, r_rmse = errors(res.poses, poses)
    assert t_rmse <= 0.01 and r_rmse <= 0.2, (t_rmse, r_rmse)
    assert not res.warnings and not res.poor.any()
    assert (res.fitness > 0.9).all() and res.converged.all()
    traj = res.trajectory()
    assert np.allclose(traj.positions, res.poses[:, :3, 3])


def test_scan_from_outside_the_map_is_flagged_not_accepted(scene, ndt_map, run):
    stamps, poses, scans = run
    import open3d as o3d

    # scan 12 is taken inside a different, unmapped hall (30 x 20 x 6 m): nothing in it matches
    hall = o3d.geometry.TriangleMesh.create_box(30.0, 20.0, 6.0).translate((-10.0, -7.0, -1.5))
    foreign = SyntheticScene(hall).scan(np.eye(4), SCAN)
    assert len(foreign) > 10000
    bad = list(scans)
    bad[12] = (scans[12][0], foreign)
    res = localize_sequence(ndt_map, bad, poses[0], NdtConfig())
    assert res.poor[12] and res.retried[12]
    assert [w.index for w in res.warnings] == [12]
    assert res.warnings[0].stamp == pytest.approx(stamps[12])
    assert "fitness" in res.warnings[0].reason
    # the flagged scan reports the motion-model prediction: close to the truth, no jump
    assert np.linalg.norm(res.poses[12, :3, 3] - poses[12, :3, 3]) < 0.05
    ok = np.arange(len(bad)) != 12
    t_rmse, r_rmse = errors(res.poses[ok], poses[ok])
    assert t_rmse <= 0.01 and r_rmse <= 0.2


def test_jump_beyond_the_motion_model_is_flagged(ndt_map, run):
    """A scan that matches well but far from the prediction (here: the scan of a different place)."""
    stamps, poses, scans = run
    bad = list(scans)
    bad[8] = (scans[8][0], scans[24][1])  # 1.6 m further along the path
    res = localize_sequence(ndt_map, bad, poses[0], NdtConfig(retry_poor=False, poor_pose="match"))
    assert res.poor[8] and "jump" in res.warnings[0].reason
    assert not res.poor[9:].any()  # the motion model was not corrupted by the jump


def test_each_scan_from_its_own_guess(ndt_map, run):
    stamps, poses, scans = run
    rng = np.random.default_rng(9)
    guesses = [p @ ypr_matrix(*rng.uniform(-0.2, 0.2, 3), *np.radians(rng.uniform(-3, 3, 3))) for p in poses[:6]]
    res = localize_each(ndt_map, scans[:6], guesses, NdtConfig())
    t_rmse, r_rmse = errors(res.poses, poses[:6])
    assert t_rmse <= 0.01 and r_rmse <= 0.2 and not res.warnings


def test_progress_and_cancellation(ndt_map, run):
    stamps, poses, scans = run
    seen: list[float] = []
    progress = Progress(report=lambda stage, f, m: seen.append(f), should_stop=lambda: len(seen) >= 4)
    with pytest.raises(Cancelled):
        localize_sequence(ndt_map, iter(scans), poses[0], NdtConfig(), progress, total=len(scans))
    assert seen == pytest.approx([0.0, 1 / 25, 2 / 25, 3 / 25])
    done: list[float] = []
    localize_sequence(ndt_map, scans[:3], poses[0], NdtConfig(), Progress(report=lambda s, f, m: done.append(f)))
    assert done[-1] == 1.0 and len(done) == 4


def test_fitness_csv(tmp_path, ndt_map, run):
    stamps, poses, scans = run
    res = localize_sequence(ndt_map, scans[:3], poses[0], NdtConfig())
    path = tmp_path / "fit.csv"
    res.write_fitness_csv(path)
    rows = path.read_text().splitlines()
    assert rows[0].startswith("stamp,fitness,rmse") and len(rows) == 4
    assert float(rows[2].split(",")[0]) == pytest.approx(stamps[1])


def test_coarse_first_match_agrees_with_the_plain_match(ndt_map, run):
    """The ground truth's speed settings (a first match on every 4th point, then all points; 1 mm translation
    increments as convergence) land where the plain match does, and stay deterministic."""
    stamps, poses, scans = run
    start = poses[0].copy()
    start[:3, 3] += [0.05, -0.03, 0.02]
    plain = localize_sequence(ndt_map, scans, start, NdtConfig())
    gt = GroundTruthConfig().ndt
    fast_config = replace(NdtConfig(), coarse_stride=gt.coarse_stride, translation_tolerance=gt.translation_tolerance,
                          rotation_tolerance=gt.rotation_tolerance)
    assert gt.coarse_stride > 1
    fast = localize_sequence(ndt_map, scans, start, fast_config)
    assert not fast.poor.any() and fast.converged.all()
    t_rmse, r_rmse = errors(fast.poses, poses)
    assert t_rmse <= 0.01 and r_rmse <= 0.2, (t_rmse, r_rmse)
    gap = np.linalg.norm(fast.poses[:, :3, 3] - plain.poses[:, :3, 3], axis=1)
    assert gap.max() < 0.003, gap.max()
    again = localize_sequence(ndt_map, scans, start, fast_config)
    assert np.array_equal(again.poses, fast.poses)


def test_coarse_stride_is_validated():
    with pytest.raises(ConfigError, match="coarse_stride"):
        NdtConfig(coarse_stride=0)
