"""Absolute and relative pose errors with evo 1.38.1's definitions and arithmetic order, vectorised.

Poses are given as positions (N, 3) and rotation matrices (N, 3, 3).

APE (Kuemmerle et al.): E_i = inv(P_i) @ Q_i for estimate P and reference Q; for ``trans`` and
``point_distance`` evo uses the position difference p_i - q_i directly (so do we).
RPE (TUM RGB-D): E_ij = inv(inv(Q_i) Q_j) @ (inv(P_i) P_j) for the index pairs (i, j).
Relations (evo's names in brackets): ``trans`` = |translation of E| (m) [translation_part],
``rot`` and ``angle_deg`` = rotation angle of E in degrees [rotation_angle_deg], ``angle_rad`` the
same in radians, ``rot_part`` = |R(E) - I|_F [rotation_part], ``full`` = |E - I|_F
[full_transformation], ``point_distance`` = for APE |p_i - q_i|, for RPE the difference of the pair
distances | |q_j - q_i| - |p_j - p_i| | [point_distance].
Each inverse and product is formed in evo's order (see se3.relative): at UTM-scale coordinates the
last digits of a centimetre error depend on it.
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np
from lidarbench.pipeline.evaluation.errors import EvaluationError
from lidarbench.pipeline.evaluation.se3 import relative, so3_log_angles

STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "sse")


class PoseRelation(str, Enum):
    TRANS = "trans"
    ROT = "rot"  # lidarbench's historical name for angle_deg
    FULL = "full"
    ROT_PART = "rot_part"
    ANGLE_DEG = "angle_deg"
    ANGLE_RAD = "angle_rad"
    POINT_DISTANCE = "point_distance"

    @property
    def unit(self) -> str:
        return _UNITS[self.value]

    @property
    def evo_name(self) -> str:
        return _EVO_NAMES[self.value]

    @property
    def needs_orientation(self) -> bool:
        return self not in (PoseRelation.TRANS, PoseRelation.POINT_DISTANCE)


_UNITS = {
    "trans": "m", "rot": "deg", "full": "-", "rot_part": "-", "angle_deg": "deg", "angle_rad": "rad",
    "point_distance": "m",
}  # fmt: skip
_EVO_NAMES = {
    "trans": "translation_part", "rot": "rotation_angle_deg", "full": "full_transformation",
    "rot_part": "rotation_part", "angle_deg": "rotation_angle_deg", "angle_rad": "rotation_angle_rad",
    "point_distance": "point_distance",
}  # fmt: skip


class DeltaUnit(str, Enum):
    FRAMES = "frames"
    METERS = "m"


def statistics(errors: np.ndarray) -> dict[str, float]:
    """rmse, mean, median, std (population), min, max, sse, computed as evo does."""
    if len(errors) == 0:
        raise EvaluationError("no errors to summarise")
    sq = np.power(errors, 2)
    return {
        "rmse": math.sqrt(np.mean(sq)),
        "mean": float(np.mean(errors)),
        "median": _median(errors),
        "std": float(np.std(errors)),
        "min": float(np.min(errors)),
        "max": float(np.max(errors)),
        "sse": float(np.sum(sq)),
    }


def _median(errors: np.ndarray) -> float:
    """np.median's value (the middle element, or the mean of the two middle ones) without its first
    call importing numpy.ma (~10 ms of a whole-process `lidarbench ape`)."""
    n = len(errors)
    k = n // 2
    if n % 2:
        return float(np.partition(errors, k)[k])
    part = np.partition(errors, [k - 1, k])
    return float(np.mean(part[k - 1 : k + 1]))


def _norms(v: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def _relation_error(e_rot: np.ndarray, e_trans: np.ndarray, relation: PoseRelation) -> np.ndarray:
    """The error of each E = [e_rot, e_trans] under ``relation`` (not point_distance)."""
    if relation is PoseRelation.TRANS:
        return _norms(e_trans)
    if relation in (PoseRelation.ROT, PoseRelation.ANGLE_DEG):
        return np.rad2deg(so3_log_angles(e_rot))
    if relation is PoseRelation.ANGLE_RAD:
        return so3_log_angles(e_rot)
    dr = e_rot - np.eye(3)
    rot_sq = np.einsum("ijk,ijk->i", dr, dr)
    if relation is PoseRelation.ROT_PART:
        return np.sqrt(rot_sq)
    return np.sqrt(rot_sq + np.einsum("ij,ij->i", e_trans, e_trans))


def ape_errors(
    ref_positions: np.ndarray,
    est_positions: np.ndarray,
    relation: PoseRelation,
    ref_rotations: np.ndarray | None = None,
    est_rotations: np.ndarray | None = None,
) -> np.ndarray:
    """Per-pose APE; rotations are needed for every relation but ``trans`` and ``point_distance``."""
    if not relation.needs_orientation:
        return _norms(est_positions - ref_positions)
    if ref_rotations is None or est_rotations is None:
        raise EvaluationError(f"APE w.r.t. {relation.value} needs orientations")
    e_rot, e_trans = relative(est_rotations, est_positions, ref_rotations, ref_positions)
    return _relation_error(e_rot, e_trans, relation)


def rpe_pairs(
    est_positions: np.ndarray, delta: float, unit: DeltaUnit, all_pairs: bool = False, rel_tol: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) of evo's RPE, chosen on the (aligned) estimate.

    Consecutive pairs: every ``delta`` frames, or each time the travelled path since the last pair
    start reaches ``delta`` metres. ``all_pairs``: from every pose, the pose ``delta`` frames later,
    or the later pose whose path distance from it is closest to ``delta`` metres (kept when within
    ``rel_tol * delta``, evo's default tolerance of 10 %)."""
    n = len(est_positions)
    if unit is DeltaUnit.FRAMES:
        if delta < 1 or float(delta) != int(delta):
            raise EvaluationError(f"delta must be a positive integer number of frames, got {delta}")
        step = int(delta)
        if all_pairs:
            i = np.arange(max(n - step, 0), dtype=np.intp)
            pairs = (i, i + step)
        else:
            ids = np.arange(0, n, step)
            pairs = (ids[:-1], ids[1:])
    else:
        if delta <= 0:
            raise EvaluationError(f"delta must be a positive distance in metres, got {delta}")
        if all_pairs:
            pairs = _path_all_pairs(est_positions, float(delta), float(delta) * rel_tol)
        else:
            ids = _path_ids(est_positions, float(delta))
            pairs = (ids[:-1], ids[1:])
    if len(pairs[0]) == 0:
        raise EvaluationError(
            f"delta = {delta} ({unit.value}) produced no pose pairs among {n} poses; try a smaller delta"
        )
    return pairs


def _path_all_pairs(positions: np.ndarray, delta: float, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """evo's all-pairs path search without its O(n^2) scan: the accumulated distance is sorted, so
    the closest candidate is next to the binary-search position. Among equal distances (a pause)
    evo's argmin takes the first, so each candidate is moved to the start of its run."""
    d = np.concatenate(([0.0], np.cumsum(_norms(positions[:-1] - positions[1:]))))
    n = len(d)
    i = np.arange(n - 1, dtype=np.intp)
    hi = np.searchsorted(d, d[i] + delta, side="left")
    best = np.full(n - 1, -1, dtype=np.intp)
    best_err = np.full(n - 1, np.inf)
    for cand in (hi - 1, hi, hi + 1):
        c = np.clip(cand, i + 1, n - 1)
        c = np.maximum(np.searchsorted(d, d[c], side="left"), i + 1)  # first of its run of equal distances
        err = np.abs((d[c] - d[i]) - delta)
        better = (err < best_err) | ((err == best_err) & (c < best))
        best = np.where(better, c, best)
        best_err = np.where(better, err, best_err)
    keep = best_err <= tol
    return i[keep], best[keep]


def _path_ids(positions: np.ndarray, delta: float) -> np.ndarray:
    """Indices where the path accumulated since the previous index reaches ``delta``.

    The running sum restarts from 0 at every chosen index, like evo's loop; cumsum adds in the same
    order, so the thresholds fall on the same poses."""
    d = np.diff(positions, axis=0)
    steps = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    ids = [0]
    start = 0  # steps[start] is the step leading to pose start + 1
    window = 1024
    while start < len(steps):
        acc = np.cumsum(steps[start : start + window])
        hit = int(np.searchsorted(acc, delta, side="left"))
        if hit == len(acc):
            if start + window >= len(steps):
                break
            window *= 2
            continue
        start += hit + 1
        ids.append(start)
        window = max(1024, 4 * (hit + 1))
    return np.asarray(ids, dtype=np.intp)


def rpe_errors(
    ref_positions: np.ndarray,
    est_positions: np.ndarray,
    pairs: tuple[np.ndarray, np.ndarray],
    relation: PoseRelation,
    ref_rotations: np.ndarray | None = None,
    est_rotations: np.ndarray | None = None,
) -> np.ndarray:
    """Per-pair RPE. Without orientations (position-only data) only ``trans`` and ``point_distance``
    are defined; ``trans`` then compares the relative translations in the world frame."""
    i, j = pairs
    if relation is PoseRelation.POINT_DISTANCE:
        ref_d = _norms(ref_positions[i] - ref_positions[j])
        est_d = _norms(est_positions[i] - est_positions[j])
        return np.abs(ref_d - est_d)
    if ref_rotations is None or est_rotations is None:
        if relation.needs_orientation:
            raise EvaluationError(f"RPE w.r.t. {relation.value} needs orientations")
        return _norms((est_positions[j] - est_positions[i]) - (ref_positions[j] - ref_positions[i]))
    q_rot, q_trans = relative(ref_rotations[i], ref_positions[i], ref_rotations[j], ref_positions[j])
    p_rot, p_trans = relative(est_rotations[i], est_positions[i], est_rotations[j], est_positions[j])
    e_rot, e_trans = relative(q_rot, q_trans, p_rot, p_trans)
    return _relation_error(e_rot, e_trans, relation)
