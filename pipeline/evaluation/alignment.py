"""Aligning an estimate to its reference: SE(3) / Sim(3) Umeyama, scale only, origin alignment, or none.

As in evo 1.38.1, the fitted transform (s, R, t) maps every estimated pose P_i = [R_i, p_i] to
[R R_i, R (s p_i) + t]: the scale acts on positions only (first, as evo scales before it transforms),
orientations stay rotations. ``scale`` (evo's ``-s`` without ``-a``) applies s alone. Origin
alignment left-multiplies every estimated pose by ref_0 @ inv(est_0), formed in that order, so the
first poses coincide up to evo's own rounding; for position-only data it reduces to the translation
ref_0.p - est_0.p.

The Umeyama fit repeats evo's arithmetic step by step (means of the transposed position arrays, the
covariance as a running sum of outer products, the variance from the Frobenius norm): with UTM-scale
coordinates (6.7e6 m) a different summation order moves the fitted translation by ~1e-9 m, which is
1e-7 of a centimetre-level error.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from lidarbench.pipeline.evaluation.errors import EvaluationError
from lidarbench.pipeline.evaluation.se3 import compose, inverse, matmul3, rotate, transform_matrix


class AlignMethod(str, Enum):
    SE3 = "se3"
    SIM3 = "sim3"
    SCALE = "scale"
    ORIGIN = "origin"
    NONE = "none"

    @property
    def title(self) -> str:
        return _TITLES[self.value]

    @property
    def evo_flags(self) -> str:
        """The evo_ape/evo_rpe flags that give the same alignment."""
        return _EVO_FLAGS[self.value]


_TITLES = {
    "se3": "SE(3) Umeyama alignment",
    "sim3": "Sim(3) Umeyama alignment",
    "scale": "scale correction only",
    "origin": "origin alignment",
    "none": "no alignment",
}
_EVO_FLAGS = {"se3": "-a", "sim3": "-as", "scale": "-s", "origin": "--align_origin", "none": "(none)"}


class AlignmentError(EvaluationError):
    """The alignment is not defined for the given poses (too few, degenerate)."""


@dataclass(frozen=True)
class Alignment:
    """x_ref ~= rotation @ (scale * x_est) + translation."""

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
        if self.method is AlignMethod.NONE:
            return positions
        scaled = self.scale * positions if self.method in (AlignMethod.SIM3, AlignMethod.SCALE) else positions
        if self.method is AlignMethod.SCALE:
            return scaled
        return rotate(self.rotation, scaled) + self.translation

    def apply_rotations(self, rotations: np.ndarray) -> np.ndarray:
        if self.method in (AlignMethod.NONE, AlignMethod.SCALE):
            return rotations
        return matmul3(self.rotation, rotations)

    @classmethod
    def identity(cls, method: AlignMethod = AlignMethod.NONE) -> Alignment:
        return cls(method, np.eye(3), np.zeros(3))


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares (R, t, s) with target ~= s R source + t (Umeyama 1991); inputs (N, 3), computed
    in evo's order (see the module docstring)."""
    if source.shape != target.shape or source.ndim != 2:
        raise AlignmentError(f"point sets differ in shape: {source.shape} vs {target.shape}")
    n, dim = source.shape
    # evo works on the transposes of contiguous (N, 3) arrays; the same layout gives the same sums.
    x = np.ascontiguousarray(source).T
    y = np.ascontiguousarray(target).T
    mean_x = x.mean(axis=1)
    mean_y = y.mean(axis=1)
    cx = x - mean_x[:, np.newaxis]
    cy = y - mean_y[:, np.newaxis]
    var_x = 1.0 / n * (np.linalg.norm(cx) ** 2)
    running = np.empty((dim, dim))
    for j in range(dim):
        for k in range(dim):
            # cumsum adds strictly left to right, like evo's loop over the points
            running[j, k] = np.cumsum(cy[j] * cx[k])[-1]
    cov = np.multiply(1.0 / n, running)
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < dim - 1:
        raise AlignmentError(
            f"the {n} positions used for alignment are degenerate (collinear or a single point); "
            "Umeyama alignment is not possible — try --align origin or more poses (--n-to-align)"
        )
    sign = np.eye(dim)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        sign[dim - 1, dim - 1] = -1.0
    r = u.dot(sign).dot(vt)
    s = float(1.0 / var_x * np.trace(np.diag(d).dot(sign))) if with_scale else 1.0
    t = mean_y - np.multiply(s, r.dot(mean_x))
    return r, t, s


def fit_alignment(
    method: AlignMethod | str,
    ref_positions: np.ndarray,
    est_positions: np.ndarray,
    ref_first_rotation: np.ndarray | None = None,
    est_first_rotation: np.ndarray | None = None,
    n_to_align: int | None = None,
) -> Alignment:
    """Fit the alignment on matched positions (the first ``n_to_align`` pairs when given).

    Origin alignment uses the first pair only and needs the first orientations (3x3); pass None for
    position-only trajectories to align the first positions by translation alone."""
    method = AlignMethod(method)
    if method is AlignMethod.NONE:
        return Alignment.identity()
    if len(ref_positions) == 0:
        raise AlignmentError("cannot align an empty trajectory")
    if method is AlignMethod.ORIGIN:
        return _origin(ref_positions[0], est_positions[0], ref_first_rotation, est_first_rotation)
    used = len(ref_positions) if n_to_align is None or n_to_align < 0 else min(n_to_align, len(ref_positions))
    if used < 2:
        raise AlignmentError(f"Umeyama alignment needs at least 2 matched poses, got {used}")
    with_scale = method in (AlignMethod.SIM3, AlignMethod.SCALE)
    r, t, s = umeyama(est_positions[:used], ref_positions[:used], with_scale)
    if method is AlignMethod.SCALE:
        r, t = np.eye(3), np.zeros(3)
    return Alignment(method, r, t, s, used)


def _origin(ref_p: np.ndarray, est_p: np.ndarray, ref_r: np.ndarray | None, est_r: np.ndarray | None) -> Alignment:
    if ref_r is None or est_r is None:
        return Alignment(AlignMethod.ORIGIN, np.eye(3), ref_p - est_p, 1.0, 1)
    inv_r, inv_t = inverse(est_r[None], est_p[None])
    r, t = compose(ref_r[None], ref_p[None], inv_r, inv_t)
    return Alignment(AlignMethod.ORIGIN, r[0], t[0], 1.0, 1)
