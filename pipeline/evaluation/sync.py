"""Time association of a reference and an estimated trajectory.

The semantics are those of evo 1.38.1 (`evo.core.sync.associate_trajectories`), so that matched
counts and every statistic computed on the pairs agree with evo:

* the trajectory with fewer poses is iterated (the estimate when both have the same count) and, for
  each of its stamps, the closest stamp of the other one is searched; the search offsets the
  *estimate's* stamps by ``offset`` (``est + offset`` is compared with ``ref``);
* a stamp matches when the absolute difference is ``<= max_diff``; when the two neighbours are at
  the same distance the earlier one wins;
* pairs are not one-to-one: two stamps of the shorter trajectory can match the same pose of the
  longer one;
* when the searched stamps are not sorted, the closest stamp is found by brute force (first minimum).

With ``interpolate`` the longer trajectory is then resampled at the matched stamps of the shorter
one (lerp positions, slerp rotations; clamped at its ends) instead of snapping to its closest poses.
For the usual dense ground truth this means: ground truth interpolated at the estimate's stamps.

Trajectories without stamps (KITTI) are paired by index, up to the shorter length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.evaluation.errors import EvaluationError
from lidarbench.pipeline.evaluation.se3 import slerp
from lidarbench.pipeline.trajectory.core import Trajectory

DEFAULT_MAX_DIFF = 0.01
_BRUTE_FORCE_CHUNK = 4_000_000


@dataclass(frozen=True)
class Span:
    """Pose count and first/last stamp of one side of a failed association."""

    poses: int
    first: float
    last: float


class AssociationError(EvaluationError):
    """No pose pairs could be formed. When no stamps match, the spans of both sides and the search settings
    are attached, so a caller that must not reveal the reference (hidden ground truth) can word its own message."""

    def __init__(self, message: str, reference: Span | None = None, estimate: Span | None = None,
                 max_diff: float | None = None, offset: float | None = None) -> None:
        super().__init__(message)
        self.reference = reference
        self.estimate = estimate
        self.max_diff = max_diff
        self.offset = offset


@dataclass(frozen=True)
class Association:
    """Matched pairs: ``ref`` and ``est`` have equal length, pair i is (ref[i], est[i]).

    ref_index / est_index index the input trajectories; for an interpolated side they give the
    pose *after* the interpolation point (the one evo would bracket with its predecessor)."""

    ref: Trajectory
    est: Trajectory
    ref_index: np.ndarray
    est_index: np.ndarray
    method: str  # "nearest", "interpolated" or "index"

    def __len__(self) -> int:
        return len(self.ref_index)


def match_time_indices(
    stamps_short: np.ndarray, stamps_long: np.ndarray, max_diff: float = DEFAULT_MAX_DIFF, offset: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i_short, i_long) of the best match in ``stamps_long + offset`` for every stamp of
    ``stamps_short`` that has one within ``max_diff``; ordered by i_short."""
    s1 = np.asarray(stamps_short, dtype=np.float64)
    s2 = np.asarray(stamps_long, dtype=np.float64) + offset
    if len(s1) == 0 or len(s2) == 0:
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
    if not np.all(np.diff(s2) >= 0):
        return _match_unsorted(s1, s2, max_diff)
    inside = (s1 >= s2[0] - max_diff) & (s1 <= s2[-1] + max_diff)
    i1 = np.flatnonzero(inside)
    t = s1[i1]
    upper = np.minimum(np.searchsorted(s2, t, side="right"), len(s2) - 1)
    diff_ub = s2[upper] - t
    has_lower = upper > 0
    diff_lb = np.where(has_lower, t - s2[np.maximum(upper - 1, 0)], np.inf)
    take_upper = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lower = ~take_upper & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    keep = take_upper | take_lower
    return i1[keep], np.where(take_upper, upper, upper - 1)[keep]


def _match_unsorted(s1: np.ndarray, s2: np.ndarray, max_diff: float) -> tuple[np.ndarray, np.ndarray]:
    rows = max(1, _BRUTE_FORCE_CHUNK // len(s2))
    best = np.empty(len(s1), dtype=np.intp)
    ok = np.empty(len(s1), dtype=bool)
    for start in range(0, len(s1), rows):
        d = np.abs(s2[None, :] - s1[start : start + rows, None])
        j = np.argmin(d, axis=1)
        best[start : start + rows] = j
        ok[start : start + rows] = d[np.arange(len(j)), j] <= max_diff
    i1 = np.flatnonzero(ok)
    return i1, best[i1]


def interpolate(traj: Trajectory, stamps: np.ndarray) -> tuple[Trajectory, np.ndarray]:
    """``traj`` resampled at ``stamps`` (clamped to its first/last pose outside its span);
    returns the new trajectory and, per stamp, the index of the bracketing pose after it."""
    n = len(traj)
    if n < 2:
        raise AssociationError("cannot interpolate a trajectory with fewer than two poses")
    ts = traj.stamps
    idx = np.clip(np.searchsorted(ts, stamps, side="left"), 1, n - 1)
    t0, t1 = ts[idx - 1], ts[idx]
    dt = t1 - t0
    frac = np.where(dt > 0.0, (stamps - t0) / np.where(dt > 0.0, dt, 1.0), 0.0)
    frac = np.clip(frac, 0.0, 1.0)
    p0 = traj.positions[idx - 1]
    positions = p0 + frac[:, None] * (traj.positions[idx] - p0)
    quats = slerp(traj.quaternions[idx - 1], traj.quaternions[idx], frac)
    out = Trajectory(np.array(stamps, dtype=np.float64), positions, quats, traj.has_orientation, True, dict(traj.meta))
    return out, idx


def associate(
    ref: Trajectory,
    est: Trajectory,
    max_diff: float = DEFAULT_MAX_DIFF,
    offset: float = 0.0,
    interpolated: bool = False,
) -> Association:
    """Pair the poses of ``ref`` and ``est`` (see the module docstring for the exact rules).
    ``offset`` is added to the estimate's stamps for the search only; both keep their own time."""
    if not (ref.has_stamps and est.has_stamps):
        n = min(len(ref), len(est))
        if n == 0:
            raise AssociationError("an empty trajectory has no poses to pair")
        idx = np.arange(n)
        return Association(ref.subset(idx), est.subset(idx), idx, idx, "index")
    est_longer = len(est) > len(ref)
    short, long_ = (ref, est) if est_longer else (est, ref)
    long_offset = offset if est_longer else -offset
    i_short, i_long = match_time_indices(short.stamps, long_.stamps, max_diff, long_offset)
    if len(i_short) == 0:
        raise AssociationError(
            f"no matching stamps between reference and estimate with max. time difference {max_diff} s "
            f"and time offset {offset} s (reference {_span(ref)}, estimate {_span(est)})",
            _span_of(ref), _span_of(est), max_diff, offset,
        )
    # i_short is increasing and unique: all of it means every pose, in order (no 1M-pose copy)
    short_matched = short if len(i_short) == len(short) else short.subset(i_short)
    if interpolated:
        long_matched, i_long = interpolate(long_, short_matched.stamps - long_offset)
        method = "interpolated"
    else:
        long_matched = long_.subset(i_long)
        method = "nearest"
    if est_longer:
        return Association(short_matched, long_matched, i_short, i_long, method)
    return Association(long_matched, short_matched, i_long, i_short, method)


def _span_of(traj: Trajectory) -> Span | None:
    return Span(len(traj), float(traj.stamps[0]), float(traj.stamps[-1])) if len(traj) else None


def _span(traj: Trajectory) -> str:
    if len(traj) == 0:
        return "empty"
    return f"{len(traj)} poses, {traj.stamps[0]:.6f} .. {traj.stamps[-1]:.6f} s"
