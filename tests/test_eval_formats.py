"""Synthetic estimates written in each supported format, read back with detection, scored: the
numbers equal evo's on the arrays read back, and the detected format is reported."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest
from lidarbench.pipeline.evaluation import ApeConfig, evaluate_ape
from lidarbench.pipeline.trajectory import read_trajectory, write_trajectory
from lidarbench.pipeline.trajectory.core import Trajectory
from repo import REPO_ROOT
from test_eval_support import VARIANTS, assert_stats_equal, evo_ape

GT = REPO_ROOT / "data" / "tiers" / "ground_truth"
# (ground truth, estimate format): fastlio_csv needs stamps since sensor start, as in the FAST-LIO files
CASES = [
    ("GT_indoor08.csv", "tum"),
    ("indoor01_optitrack.csv", "tiers_csv"),
    ("indoor04_fastlio_os128.csv", "fastlio_csv"),
    ("GT_opti_forest01.csv", "euroc"),
    ("GT_indoor10.csv", "kitti"),
]


def _window(traj: Trajectory, n: int = 400) -> Trajectory:
    return traj.subset(np.arange(min(n, len(traj))))


@pytest.mark.parametrize("variant", ["rigid", "noisy", "time_shifted"])
@pytest.mark.parametrize(("gt_name", "fmt"), CASES, ids=[c[1] for c in CASES])
def test_estimate_in_each_format_scores_like_evo(tmp_path: Path, gt_name: str, fmt: str, variant: str) -> None:
    gt = _window(read_trajectory(GT / gt_name).trajectory)
    maker, offset = VARIANTS[variant]
    est = maker(gt, np.random.default_rng(zlib.crc32(f"{gt_name}{variant}".encode())))
    path = write_trajectory(tmp_path / f"est.{fmt}.txt", est, fmt)
    read = read_trajectory(path)
    assert read.format == fmt and read.detected
    ref = gt
    if fmt == "kitti":  # no stamps: paired by index, so the reference is written as KITTI too
        assert not read.trajectory.has_stamps
        ref = read_trajectory(write_trajectory(tmp_path / "ref.kitti.txt", gt, "kitti")).trajectory
        offset = 0.0
    for align in ("se3", "sim3", "origin", "none"):
        for relation in ("trans", "rot", "full"):
            ours = evaluate_ape(ref, read.trajectory, ApeConfig(align=align, pose_relation=relation, offset=offset))
            evo = evo_ape(ref, read.trajectory, align, relation, offset=offset)
            assert ours.matched == evo.matched
            assert_stats_equal(ours.stats, evo.stats, f"{fmt} {variant} {align} {relation}")
    if fmt == "kitti":
        assert ours.association == "index"
