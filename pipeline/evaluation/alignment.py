"""Aligning an estimate to its reference: SE(3) / Sim(3) Umeyama, origin alignment, or none.

As in evo 1.38.1, the fitted transform (s, R, t) maps every estimated pose P_i = [R_i, p_i] to
[R R_i, s R p_i + t]: the scale acts on positions only, orientations stay rotations.
Origin alignment left-multiplies every estimated pose by ref_0 @ inv(est_0), so the first poses
coincide; for position-only data it reduces to the translation ref_0.p - est_0.p.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from lidarbench.pipeline.evaluation.errors import EvaluationError
from lidarbench.pipeline.evaluation.se3 import quaternions_to_matrices, transform_matrix


class AlignMethod(str, Enum):
    SE3 = "se3"
    SIM3 = "sim3"
    ORIGIN = "origin"
    NONE = "none"


class AlignmentError(EvaluationError):
    """The alignment is not defined for the given poses (too few, degenerate)."""


@dataclass(frozen=True)
class Alignment:
    """x_ref ~= scale * rotation @ x_est + translation."""

    method: AlignMethod
    rotation: np.ndarray
    translation: np.ndarray
    scale: float = 1.0
    poses_used: int = 0

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 Sim(3) matrix [s R, t; 0 1] (evo's alignment_transformation_sim3)."""
        return transform_matrix(self.rotation, self.translation, self.scale)

    def apply_positions(self, positions: np.ndarray) -> np.ndarray:
        # Column by column: an (N, 3) @ (3, 3) product goes through BLAS, which is many times
        # slower for an inner dimension of 3 (0.3-1.8 s for a million poses against 0.07 s).
        sr = self.scale * self.rotation
        out = np.empty_like(positions, dtype=np.float64)
        for i in range(3):
            out[:, i] = sr[i, 0] * positions[:, 0] + sr[i, 1] * positions[:, 1] + sr[i, 2] * positions[:, 2]
            out[:, i] += self.translation[i]
        return out

    def apply_rotations(self, rotations: np.ndarray) -> np.ndarray:
        return np.matmul(self.rotation, rotations)

    @classmethod
    def identity(cls, method: AlignMethod = AlignMethod.NONE) -> Alignment:
        return cls(method, np.eye(3), np.zeros(3))


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares (R, t, s) with target ~= s R source + t (Umeyama 1991); inputs (N, 3)."""
    if source.shape != target.shape or source.ndim != 2:
        raise AlignmentError(f"point sets differ in shape: {source.shape} vs {target.shape}")
    n, dim = source.shape
    mean_s = source.mean(axis=0)
    mean_t = target.mean(axis=0)
    cs = source - mean_s
    ct = target - mean_t
    cov = (ct.T @ cs) / n
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < dim - 1:
        raise AlignmentError(
            f"the {n} positions used for alignment are degenerate (collinear or a single point); "
            "Umeyama alignment is not possible — try --align origin or more poses (--n-to-align)"
        )
    sign = np.ones(dim)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        sign[-1] = -1.0
    r = (u * sign) @ vt
    if with_scale:
        var_s = np.einsum("ij,ij->", cs, cs) / n
        s = float((d * sign).sum() / var_s)
    else:
        s = 1.0
    t = mean_t - s * (r @ mean_s)
    return r, t, s


def fit_alignment(
    method: AlignMethod | str,
    ref_positions: np.ndarray,
    est_positions: np.ndarray,
    ref_first_quaternion: np.ndarray | None = None,
    est_first_quaternion: np.ndarray | None = None,
    n_to_align: int | None = None,
) -> Alignment:
    """Fit the alignment on matched positions (the first ``n_to_align`` pairs when given).

    Origin alignment uses the first pair only and needs the first orientations; pass None for
    position-only trajectories to align the first positions by translation alone."""
    method = AlignMethod(method)
    if method is AlignMethod.NONE:
        return Alignment.identity()
    if len(ref_positions) == 0:
        raise AlignmentError("cannot align an empty trajectory")
    if method is AlignMethod.ORIGIN:
        return _origin(ref_positions[0], est_positions[0], ref_first_quaternion, est_first_quaternion)
    used = len(ref_positions) if n_to_align is None or n_to_align < 0 else min(n_to_align, len(ref_positions))
    if used < 2:
        raise AlignmentError(f"Umeyama alignment needs at least 2 matched poses, got {used}")
    r, t, s = umeyama(est_positions[:used], ref_positions[:used], method is AlignMethod.SIM3)
    return Alignment(method, r, t, s, used)


def _origin(ref_p: np.ndarray, est_p: np.ndarray, ref_q: np.ndarray | None, est_q: np.ndarray | None) -> Alignment:
    if ref_q is None or est_q is None:
        return Alignment(AlignMethod.ORIGIN, np.eye(3), ref_p - est_p, 1.0, 1)
    r_ref = quaternions_to_matrices(ref_q[None])[0]
    r_est = quaternions_to_matrices(est_q[None])[0]
    r = r_ref @ r_est.T
    return Alignment(AlignMethod.ORIGIN, r, ref_p - r @ est_p, 1.0, 1)
