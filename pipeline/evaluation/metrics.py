"""Absolute and relative pose errors with evo 1.38.1's definitions, vectorised.

Poses are given as positions (N, 3) and rotation matrices (N, 3, 3).

APE (Kuemmerle et al.): E_i = inv(P_i) @ Q_i for estimate P and reference Q.
RPE (TUM RGB-D): E_ij = inv(inv(Q_i) Q_j) @ (inv(P_i) P_j) for the index pairs (i, j).
Relations: ``trans`` = |translation of E| (m; for APE simply |p_i - q_i|), ``rot`` = rotation angle
of E in degrees, ``full`` = Frobenius norm of E - I (dimensionless, evo's "full transformation").
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np
from lidarbench.pipeline.evaluation.errors import EvaluationError
from lidarbench.pipeline.evaluation.se3 import rotation_angles

STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "sse")


class PoseRelation(str, Enum):
    TRANS = "trans"
    ROT = "rot"
    FULL = "full"

    @property
    def unit(self) -> str:
        return {"trans": "m", "rot": "deg", "full": "-"}[self.value]

    @property
    def needs_orientation(self) -> bool:
        return self is not PoseRelation.TRANS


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
        "median": float(np.median(errors)),
        "std": float(np.std(errors)),
        "min": float(np.min(errors)),
        "max": float(np.max(errors)),
        "sse": float(np.sum(sq)),
    }


def _relation_error(e_rot: np.ndarray | None, e_trans: np.ndarray, relation: PoseRelation) -> np.ndarray:
    if relation is PoseRelation.TRANS:
        return np.sqrt(np.einsum("ij,ij->i", e_trans, e_trans))
    assert e_rot is not None
    if relation is PoseRelation.ROT:
        return np.rad2deg(rotation_angles(e_rot))
    dr = e_rot - np.eye(3)
    return np.sqrt(np.einsum("ijk,ijk->i", dr, dr) + np.einsum("ij,ij->i", e_trans, e_trans))


def ape_errors(
    ref_positions: np.ndarray,
    est_positions: np.ndarray,
    relation: PoseRelation,
    ref_rotations: np.ndarray | None = None,
    est_rotations: np.ndarray | None = None,
) -> np.ndarray:
    """Per-pose APE; rotations are needed for ``rot`` and ``full`` only."""
    if relation is PoseRelation.TRANS:
        return _relation_error(None, est_positions - ref_positions, relation)
    if ref_rotations is None or est_rotations is None:
        raise EvaluationError(f"APE w.r.t. {relation.value} needs orientations")
    est_rt = np.swapaxes(est_rotations, 1, 2)
    e_rot = np.matmul(est_rt, ref_rotations)
    e_trans = np.einsum("nij,nj->ni", est_rt, ref_positions - est_positions)
    return _relation_error(e_rot, e_trans, relation)


def rpe_pairs(est_positions: np.ndarray, delta: float, unit: DeltaUnit) -> tuple[np.ndarray, np.ndarray]:
    """Consecutive index pairs (i, j) of evo's RPE with all_pairs=False, chosen on the estimate:
    every ``delta`` frames, or each time the travelled path since the last pair start reaches
    ``delta`` metres."""
    n = len(est_positions)
    if unit is DeltaUnit.FRAMES:
        if delta < 1 or float(delta) != int(delta):
            raise EvaluationError(f"delta must be a positive integer number of frames, got {delta}")
        ids = np.arange(0, n, int(delta))
    else:
        if delta <= 0:
            raise EvaluationError(f"delta must be a positive distance in metres, got {delta}")
        ids = _path_ids(est_positions, float(delta))
    if len(ids) < 2:
        raise EvaluationError(
            f"delta = {delta} ({unit.value}) produced no pose pairs among {n} poses; try a smaller delta"
        )
    return ids[:-1], ids[1:]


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
    """Per-pair RPE. Without orientations (position-only data) only ``trans`` is defined and the
    relative translations are taken in the world frame (rotations treated as identity)."""
    i, j = pairs
    if ref_rotations is None or est_rotations is None:
        if relation.needs_orientation:
            raise EvaluationError(f"RPE w.r.t. {relation.value} needs orientations")
        e = (est_positions[j] - est_positions[i]) - (ref_positions[j] - ref_positions[i])
        return _relation_error(None, e, relation)
    q_rot, q_trans = _relative(ref_rotations, ref_positions, i, j)
    p_rot, p_trans = _relative(est_rotations, est_positions, i, j)
    q_rot_t = np.swapaxes(q_rot, 1, 2)
    e_rot = np.matmul(q_rot_t, p_rot)
    e_trans = np.einsum("nij,nj->ni", q_rot_t, p_trans - q_trans)
    return _relation_error(e_rot, e_trans, relation)


def _relative(
    rotations: np.ndarray, positions: np.ndarray, i: np.ndarray, j: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    ri_t = np.swapaxes(rotations[i], 1, 2)
    return np.matmul(ri_t, rotations[j]), np.einsum("nij,nj->ni", ri_t, positions[j] - positions[i])
