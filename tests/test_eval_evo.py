"""APE on every shipped ground-truth file, read by our reader, against synthetic estimates made from
it: every statistic and the matched count equal evo 1.38.1's for SE(3), Sim(3), origin and no
alignment and for the three pose relations. evo is fed the very arrays we score (its own file
reader handles nanosecond stamps differently)."""

from __future__ import annotations

import zlib
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from lidarbench.pipeline.evaluation import ApeConfig, RpeConfig, evaluate_ape, evaluate_rpe
from lidarbench.pipeline.trajectory import read_trajectory
from lidarbench.pipeline.trajectory.core import Trajectory
from repo import REPO_ROOT
from test_eval_support import VARIANTS, EvoRun, assert_stats_equal, evo_ape, evo_rpe

GT_FILES = sorted((REPO_ROOT / "data" / "tiers" / "ground_truth").glob("*.csv"))
WINDOW = 300  # estimates cover a window of the run, to keep evo's per-pose Python loops quick
ALIGNS = ("se3", "sim3", "origin", "none")


@cache
def _ground_truth(name: str) -> Trajectory:
    return read_trajectory(REPO_ROOT / "data" / "tiers" / "ground_truth" / name).trajectory


def _estimate(name: str, variant: str) -> tuple[Trajectory, Trajectory, float]:
    gt = _ground_truth(name)
    rng = np.random.default_rng(zlib.crc32(f"{name}/{variant}".encode()))
    start = int(rng.integers(0, max(1, len(gt) - WINDOW)))
    maker, offset = VARIANTS[variant]
    return gt, maker(gt.subset(np.arange(start, min(len(gt), start + WINDOW))), rng), offset


def test_every_shipped_ground_truth_file_is_covered() -> None:
    assert len(GT_FILES) == 17
    assert {p.name for p in GT_FILES} >= {"GT_indoor06.csv", "GT_road03.csv", "forest01_optitrack.csv",
                                          "indoor04_fastlio_os128.csv"}


@pytest.mark.slow
@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("path", GT_FILES, ids=lambda p: Path(p).stem)
def test_ape_equals_evo_on_real_ground_truth(path: Path, variant: str) -> None:
    gt, est, offset = _estimate(path.name, variant)
    relations = ("trans", "rot", "full") if gt.has_orientation else ("trans",)
    for align in ALIGNS:
        # GT_road03 has no usable orientation: our origin alignment is then a translation, which is
        # evo's origin alignment of the same positions with identity orientations.
        position_only_origin = align == "origin" and not gt.has_orientation
        n_to_align = len(est) // 3 if variant == "drifted" and align in ("se3", "sim3") else None
        for relation in relations:
            ours = evaluate_ape(gt, est, ApeConfig(align=align, pose_relation=relation, offset=offset,
                                                   n_to_align=n_to_align))
            evo = evo_ape(gt, est, align, relation, offset=offset, n_to_align=n_to_align,
                          identity_orientation=position_only_origin)
            context = f"{path.name} {variant} {align} {relation}"
            assert ours.matched == evo.matched, context
            assert_stats_equal(ours.stats, evo.stats, context)
            np.testing.assert_allclose(ours.errors, evo.error, rtol=0, atol=1e-9, err_msg=context)
        assert 0.0 < ours.coverage <= 1.0


@pytest.mark.slow
@pytest.mark.parametrize("path", GT_FILES, ids=lambda p: Path(p).stem)
def test_interpolated_ape_equals_evo(path: Path) -> None:
    gt, est, _ = _estimate(path.name, "subsampled")
    relations = ("trans", "rot") if gt.has_orientation else ("trans",)
    for relation in relations:
        ours = evaluate_ape(gt, est, ApeConfig(align="se3", pose_relation=relation, interpolate=True))
        evo = evo_ape(gt, est, "se3", relation, interpolate=True)
        assert ours.matched == evo.matched and ours.association == "interpolated"
        assert_stats_equal(ours.stats, evo.stats, f"{path.name} interpolated {relation}")


def _evo_rpe(gt: Trajectory, est: Trajectory, config: RpeConfig) -> EvoRun:
    args = (config.pose_relation.value, config.delta, config.delta_unit.value)
    if gt.has_orientation:
        return evo_rpe(gt, est, config.align.value, *args)
    # Position-only (GT_road03): we compare relative translations in the world frame after alignment.
    # evo has no such mode (it would express them in the frame of made-up orientations), so evo gets
    # the positions we aligned (the alignment itself is checked by the APE tests), identity
    # orientations and no alignment: its RPE is then exactly that world-frame difference.
    alignment = evaluate_ape(gt, est, ApeConfig(align=config.align)).alignment
    aligned = Trajectory(est.stamps, alignment.apply_positions(est.positions), est.quaternions, False)
    return evo_rpe(gt, aligned, "none", *args, identity_orientation=True)


@pytest.mark.slow
@pytest.mark.parametrize("path", GT_FILES, ids=lambda p: Path(p).stem)
def test_rpe_equals_evo_on_real_ground_truth(path: Path) -> None:
    gt, est, _ = _estimate(path.name, "drifted")
    relations = ("trans", "rot", "full") if gt.has_orientation else ("trans",)
    for align in ("se3", "sim3"):
        for delta, unit in ((1, "frames"), (10, "frames"), (0.5, "m"), (2.0, "m")):
            for relation in relations:
                context = f"{path.name} {align} {delta} {unit} {relation}"
                config = RpeConfig(align=align, pose_relation=relation, delta=delta, delta_unit=unit)
                try:
                    evo = _evo_rpe(gt, est, config)
                except Exception as e:  # evo refuses a delta longer than the path: so must we
                    with pytest.raises(ValueError):
                        evaluate_rpe(gt, est, config)
                    assert "empty index list" in str(e), context
                    continue
                ours = evaluate_rpe(gt, est, config)
                assert ours.matched == evo.matched, context
                assert ours.pairs == len(evo.error), context
                assert_stats_equal(ours.stats, evo.stats, context)


@pytest.mark.slow
def test_full_length_indoor06_with_duplicate_stamps_equals_evo() -> None:
    """The longest-but-one file at full length (14,872 poses, 8,445 repeated stamps)."""
    gt = _ground_truth("GT_indoor06.csv")
    rng = np.random.default_rng(6)
    for variant in ("noisy", "time_shifted"):
        maker, offset = VARIANTS[variant]
        est = maker(gt, rng)
        for align in ALIGNS:
            ours = evaluate_ape(gt, est, ApeConfig(align=align, offset=offset))
            evo = evo_ape(gt, est, align, "trans", offset=offset)
            assert ours.matched == evo.matched
            assert_stats_equal(ours.stats, evo.stats, f"indoor06 full {variant} {align}")
