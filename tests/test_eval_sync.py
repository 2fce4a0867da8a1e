"""Association: identical to evo 1.38.1's sync on the corner cases (ties, duplicates, unsorted
stamps, offsets, equal lengths, many-to-one), plus index pairing and interpolation."""

from __future__ import annotations

import numpy as np
import pytest
from evo.core import sync as evo_sync
from lidarbench.pipeline.evaluation.sync import AssociationError, associate, interpolate, match_time_indices
from lidarbench.pipeline.trajectory.core import Trajectory
from test_eval_support import evo_path


def _traj(stamps: np.ndarray, rng: np.random.Generator, has_stamps: bool = True) -> Trajectory:
    n = len(stamps)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return Trajectory(np.asarray(stamps, dtype=float), rng.normal(size=(n, 3)), q, True, has_stamps)


def _evo_indices(s1: np.ndarray, s2: np.ndarray, max_diff: float, offset: float) -> tuple[list[int], list[int]]:
    return evo_sync.matching_time_indices(s1, s2, max_diff, offset)


STAMP_CASES = {
    # exact binary fractions make the tie (equal distance to both neighbours) really equal
    "ties": (np.arange(0, 10, 0.5) + 0.25, np.arange(0, 10, 0.5), 0.25),
    "ties_above_max_diff": (np.arange(0, 10, 0.5) + 0.25, np.arange(0, 10, 0.5), 0.125),
    "duplicates": (np.repeat(np.arange(0, 5, 0.25), 2), np.repeat(np.arange(0, 5, 0.5), 3), 0.125),
    "outside_range": (np.linspace(-3, 13, 200), np.linspace(0, 10, 1001), 0.01),
    "sparse_vs_dense": (np.linspace(0, 10, 37), np.linspace(0, 10, 10_001), 0.0005),
    "floating_point": (np.round(np.arange(0, 3, 0.01), 2), np.round(np.arange(0, 3, 0.01) + 0.01, 2), 0.01),
}


@pytest.mark.parametrize("offset", [0.0, 0.3, -1.25])
@pytest.mark.parametrize("case", list(STAMP_CASES))
def test_match_time_indices_equals_evo(case: str, offset: float) -> None:
    s1, s2, max_diff = STAMP_CASES[case]
    ours = match_time_indices(s1, s2, max_diff, offset)
    evo = _evo_indices(s1, s2.copy(), max_diff, offset)
    assert ours[0].tolist() == evo[0]
    assert ours[1].tolist() == evo[1]


def test_unsorted_stamps_use_the_first_closest_like_evo() -> None:
    rng = np.random.default_rng(3)
    s2 = np.round(rng.uniform(0, 10, 500), 2)  # shuffled, with repeats
    s1 = np.round(rng.uniform(-0.5, 10.5, 300), 2)
    ours = match_time_indices(s1, s2, 0.02, 0.1)
    evo = _evo_indices(s1, s2.copy(), 0.02, 0.1)
    assert ours[0].tolist() == evo[0] and ours[1].tolist() == evo[1]
    assert len(evo[0]) > 50


@pytest.mark.parametrize("interpolated", [False, True])
@pytest.mark.parametrize("sizes", [(400, 150), (150, 400), (300, 300)])
def test_associate_equals_evo(sizes: tuple[int, int], interpolated: bool) -> None:
    """Which side is iterated (the shorter; the estimate on equal counts) and the offset's sign."""
    rng = np.random.default_rng(sizes[0] * 7 + sizes[1])
    ref = _traj(np.sort(rng.uniform(0, 30, sizes[0])), rng)
    est = _traj(np.sort(rng.uniform(0, 30, sizes[1])) + 0.4, rng)
    ours = associate(ref, est, max_diff=0.05, offset=-0.4, interpolated=interpolated)
    method = evo_sync.SyncMethod.interpolation if interpolated else evo_sync.SyncMethod.nearest_time
    tr, te = evo_sync.associate_trajectories(evo_path(ref), evo_path(est), sync_method=method, max_diff=0.05,
                                             offset_2=-0.4)
    assert len(ours) == tr.num_poses == te.num_poses
    np.testing.assert_array_equal(ours.ref.stamps, tr.timestamps)
    np.testing.assert_array_equal(ours.est.stamps, te.timestamps)
    np.testing.assert_allclose(ours.ref.positions, tr.positions_xyz, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ours.est.positions, te.positions_xyz, rtol=0, atol=1e-12)
    # same rotation, whatever the quaternion sign
    for q_ours, q_evo in ((ours.ref.quaternions, tr.orientations_quat_wxyz), (ours.est.quaternions,
                                                                            te.orientations_quat_wxyz)):
        dots = np.abs(np.einsum("ij,ij->i", q_ours[:, [3, 0, 1, 2]], q_evo))
        np.testing.assert_allclose(dots, 1.0, atol=1e-12)


def test_pairs_are_not_one_to_one() -> None:
    rng = np.random.default_rng(0)
    ref = _traj(np.array([0.9, 0.95, 1.0, 1.05, 1.1]), rng)
    est = _traj(np.array([1.0, 3.0, 4.0, 5.0, 6.0, 7.0]), rng)
    # ref is the shorter, so it is iterated: all five ref poses take estimate 0
    a = associate(ref, est, max_diff=0.2)
    assert a.ref_index.tolist() == [0, 1, 2, 3, 4] and a.est_index.tolist() == [0, 0, 0, 0, 0]
    # swapped roles: the estimate is now the shorter one and is iterated, same pairs mirrored
    b = associate(est, ref, max_diff=0.2)
    assert b.ref_index.tolist() == [0, 0, 0, 0, 0] and b.est_index.tolist() == [0, 1, 2, 3, 4]
    # with equal counts the estimate is iterated: est 0 (t=1.0) takes only ref 2 (t=1.0)
    c = associate(ref, est.subset(np.arange(5)), max_diff=0.2)
    assert c.est_index.tolist() == [0] and c.ref_index.tolist() == [2]


def test_no_match_names_both_spans() -> None:
    rng = np.random.default_rng(1)
    with pytest.raises(AssociationError, match=r"no matching stamps.*reference 3 poses.*estimate 2 poses"):
        associate(_traj(np.array([0.0, 1.0, 2.0]), rng), _traj(np.array([100.0, 101.0]), rng))


def test_index_pairing_without_stamps() -> None:
    rng = np.random.default_rng(2)
    ref = _traj(np.arange(10.0), rng)
    est = _traj(np.arange(7.0), rng, has_stamps=False)
    a = associate(ref, est, max_diff=0.0, offset=99.0)
    assert a.method == "index" and len(a) == 7
    np.testing.assert_array_equal(a.ref.positions, ref.positions[:7])


def test_interpolation_is_lerp_and_slerp_clamped() -> None:
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    q1 = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 deg about z
    traj = Trajectory(np.array([0.0, 2.0]), np.array([[0.0, 0, 0], [2.0, 4.0, 0]]), np.stack([q0, -q1]))
    out, _ = interpolate(traj, np.array([-1.0, 0.5, 1.0, 3.0]))
    np.testing.assert_allclose(out.positions[:, :2], [[0, 0], [0.5, 1.0], [1.0, 2.0], [2.0, 4.0]])
    yaw = 2 * np.arctan2(np.abs(out.quaternions[:, 2]), np.abs(out.quaternions[:, 3]))
    # -q1 is the same rotation: slerp takes the short arc
    np.testing.assert_allclose(np.rad2deg(yaw), [0.0, 22.5, 45.0, 90.0], atol=1e-9)
