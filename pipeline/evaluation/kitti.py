"""The KITTI odometry segment metric (as the KITTI devkit's evaluate_odometry).

From every ``step``-th pose (10 frames in the devkit, i.e. one second at 10 Hz) and for every
segment length L in 100, 200, ..., 800 m of *reference* path, the segment ends at the first pose
whose reference path distance exceeds start + L. The error pose is
inv(inv(P_a) P_b) @ (inv(Q_a) Q_b); its translation norm / L and rotation angle / L are averaged
over all segments. Results: translation error in % and rotation error in deg per 100 m.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from lidarbench.pipeline.evaluation.se3 import rotation_angles

KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


@dataclass(frozen=True)
class KittiResult:
    """The segment metric averaged over all segments, and per segment length."""

    translation_percent: float
    rotation_deg_per_100m: float
    segments: int
    per_length: dict[float, tuple[float, float, int]] = field(default_factory=dict)  # L -> (%, deg/100m, n)

    def to_dict(self) -> dict[str, object]:
        return {
            "translation_percent": self.translation_percent,
            "rotation_deg_per_100m": self.rotation_deg_per_100m,
            "segments": self.segments,
            "per_length": {
                f"{k:g}": {"translation_percent": v[0], "rotation_deg_per_100m": v[1], "segments": v[2]}
                for k, v in self.per_length.items()
            },
        }


def kitti_segment_errors(
    ref_positions: np.ndarray,
    ref_rotations: np.ndarray,
    est_positions: np.ndarray,
    est_rotations: np.ndarray,
    lengths: tuple[float, ...] = KITTI_LENGTHS,
    step: int = 10,
) -> KittiResult | None:
    """The metric over matched poses, or None when the reference path is shorter than every length."""
    steps = np.linalg.norm(np.diff(ref_positions, axis=0), axis=1)
    dist = np.concatenate([[0.0], np.cumsum(steps)])
    firsts = np.arange(0, len(dist), step)
    t_all: list[np.ndarray] = []
    r_all: list[np.ndarray] = []
    per_length: dict[float, tuple[float, float, int]] = {}
    for length in lengths:
        lasts = np.searchsorted(dist, dist[firsts] + length, side="right")
        ok = lasts < len(dist)
        a, b = firsts[ok], lasts[ok]
        if len(a) == 0:
            continue
        t_err, r_err = _segment_errors(ref_positions, ref_rotations, est_positions, est_rotations, a, b)
        t_rel, r_rel = t_err / length, r_err / length
        per_length[length] = (100.0 * float(t_rel.mean()), float(np.rad2deg(r_rel.mean()) * 100.0), len(a))
        t_all.append(t_rel)
        r_all.append(r_rel)
    if not t_all:
        return None
    t = np.concatenate(t_all)
    r = np.concatenate(r_all)
    return KittiResult(100.0 * float(t.mean()), float(np.rad2deg(r.mean()) * 100.0), len(t), per_length)


def _segment_errors(
    qp: np.ndarray, qr: np.ndarray, pp: np.ndarray, pr: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    qa_t = np.swapaxes(qr[a], 1, 2)
    pa_t = np.swapaxes(pr[a], 1, 2)
    q_rot, q_trans = np.matmul(qa_t, qr[b]), np.einsum("nij,nj->ni", qa_t, qp[b] - qp[a])
    p_rot, p_trans = np.matmul(pa_t, pr[b]), np.einsum("nij,nj->ni", pa_t, pp[b] - pp[a])
    # error = inv(P_rel) @ Q_rel
    p_rot_t = np.swapaxes(p_rot, 1, 2)
    e_rot = np.matmul(p_rot_t, q_rot)
    e_trans = np.einsum("nij,nj->ni", p_rot_t, q_trans - p_trans)
    return np.linalg.norm(e_trans, axis=1), rotation_angles(e_rot)
