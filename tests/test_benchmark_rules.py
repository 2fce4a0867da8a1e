"""The ranking rules of pipeline/benchmark on plain data: the benchmark set, stable ranks, the ground-truth
copy test on the shipped Indoor06 ground truth (downloaded, resampled, re-framed, perturbed) against
realistic estimates, the duplicate fingerprint and the sequence suggestion."""

from __future__ import annotations

import numpy as np
import pytest
from lidarbench.pipeline.benchmark.guards import copy_of_ground_truth, fingerprint, stamp_share
from lidarbench.pipeline.benchmark.ranking import RankInput, benchmark_set, ranks
from lidarbench.pipeline.benchmark.suggest import Span, suggest_sequence
from lidarbench.pipeline.evaluation import ApeConfig, evaluate_ape
from lidarbench.pipeline.geometry import matrices_to_pose, pose_matrices, ypr_matrix
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.server.scoring import load_ground_truth
from lidarbench.server.seed import DEMO_RUNS, demo_trajectory


@pytest.fixture(scope="module")
def gt():
    return load_ground_truth(load_manifest(), "Indoor06")[1]


def test_benchmark_set_is_the_papers_table3_sequences():
    full = benchmark_set(load_manifest())
    assert full.sequences == ("Forest01", "Forest02", "Indoor06", "Indoor07", "Indoor08", "Indoor09", "Indoor10",
                              "Indoor11", "Road03")
    assert benchmark_set(load_manifest(), "forest").sequences == ("Forest01", "Forest02")


def test_only_complete_rows_rank_and_diverged_sequences_rank_last():
    rows = [RankInput(9, 0, 0.10), RankInput(1, 0, 0.001), RankInput(9, 3, 0.05), RankInput(9, 0, 0.10),
            RankInput(9, 9, None), RankInput(9, 0, 0.2)]
    assert ranks(rows, 9) == [1, None, 4, 1, None, 3]


def _ape_rmse(gt: Trajectory, est: Trajectory) -> float:
    return evaluate_ape(gt, est, ApeConfig(align="se3")).rmse_trans


def _copies(gt: Trajectory) -> dict[str, Trajectory]:
    rng = np.random.default_rng(3)
    stamps = np.arange(gt.stamps[0] + 0.05, gt.stamps[-1] - 0.05, 0.1)
    idx = np.clip(np.searchsorted(gt.stamps, stamps), 0, len(gt) - 1)
    resampled = np.column_stack([np.interp(stamps, gt.stamps, gt.positions[:, k]) for k in range(3)])
    world = ypr_matrix(3.0, -2.0, 0.5, 1.1, 0.0, 0.0)
    moved = matrices_to_pose(world @ pose_matrices(gt.positions, gt.quaternions))
    return {
        "downloaded": gt,
        "resampled": Trajectory(stamps, resampled, gt.quaternions[idx]),
        "re-framed": Trajectory(gt.stamps, moved[0], moved[1]),
        "perturbed 1 mm": Trajectory(gt.stamps, gt.positions + rng.normal(0, 0.001, gt.positions.shape),
                                     gt.quaternions),
    }


def test_ground_truth_copies_are_refused_and_real_estimates_are_not(gt):
    for name, est in _copies(gt).items():
        verdict = copy_of_ground_truth([_ape_rmse(gt, est)], est.stamps, gt.stamps, "MOCAP")
        assert verdict is not None, name
        assert "reproduces the ground truth" in verdict.reason
    manifest = load_manifest()
    from lidarbench.pipeline.trajectory.read import parse_trajectory

    for run in (r for r in DEMO_RUNS if r.sequence == "Indoor06"):
        est = parse_trajectory(demo_trajectory(manifest, run).encode(), "demo.tum").trajectory
        rmse = evaluate_ape(gt, est, ApeConfig(align="se3", extrinsic=manifest.extrinsic(run.sensor).matrix()))
        assert copy_of_ground_truth([rmse.rmse_trans], est.stamps, gt.stamps, "MOCAP") is None
    # the best published Table III figure (15 mm mean APE) with stamps copied from the ground truth: kept
    assert copy_of_ground_truth([0.015], gt.stamps, gt.stamps, "MOCAP") is None
    assert copy_of_ground_truth([0.008], gt.stamps, gt.stamps, "MOCAP") is not None
    assert copy_of_ground_truth([0.008], gt.stamps + 0.0371, gt.stamps, "MOCAP") is None


def test_stamp_share():
    assert stamp_share(np.array([1.0, 2.0, 3.00005, 9.0]), np.array([1.0, 2.0, 3.0])) == 0.75


def test_fingerprint_ignores_formatting_but_not_poses(gt):
    a = fingerprint(gt.stamps, gt.positions, gt.quaternions)
    assert a == fingerprint(gt.stamps + 1e-8, gt.positions.copy(), -gt.quaternions)
    nudged = gt.positions.copy()
    nudged[-1, 0] += 1e-5
    assert a != fingerprint(gt.stamps, nudged, gt.quaternions)


def test_sequence_suggested_from_overlap():
    spans = [Span("Indoor06", 100.0, 164.0), Span("Indoor07", 200.0, 273.0)]
    assert suggest_sequence(101.0, 160.0, spans).sequence == "Indoor06"
    assert suggest_sequence(150.0, 250.0, spans).sequence == "Indoor07"  # 50 s inside Indoor07, 14 in Indoor06
    assert suggest_sequence(500.0, 600.0, spans) is None
