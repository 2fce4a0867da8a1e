"""Rotation R(roll, pitch, yaw) = Rx(roll) Ry(pitch) Rz(yaw) (PCL's convention) and its first and
second derivatives, precomputed once per NDT evaluation (Magnusson 2009, eqs. 6.19 and 6.21)."""

from __future__ import annotations

import numpy as np


def _axis_factors(angle: float, axis: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The elementary rotation about `axis`, and its first and second derivative."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r, dr, ddr = np.eye(3), np.zeros((3, 3)), np.zeros((3, 3))
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    dr[i, i], dr[i, j], dr[j, i], dr[j, j] = -s, -c, c, -s
    ddr[i, i], ddr[i, j], ddr[j, i], ddr[j, j] = -c, s, -s, -c
    return r, dr, ddr


def rotation_derivatives(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R (3, 3), dR/d(angle_k) (3, 3, 3) and d2R/d(angle_j)d(angle_k) (9, 3, 3), index 3 j + k."""
    factors = [_axis_factors(float(a), k) for k, a in enumerate(angles)]
    rot = _product(factors, [0, 0, 0])
    d_rot = np.stack([_product(factors, [int(k == axis) for axis in range(3)]) for k in range(3)])
    dd_rot = np.empty((9, 3, 3))
    for j in range(3):
        for k in range(3):
            order = [int(j == axis) + int(k == axis) for axis in range(3)]
            dd_rot[3 * j + k] = _product(factors, order)
    return rot, d_rot, dd_rot


def _product(factors: list[tuple[np.ndarray, np.ndarray, np.ndarray]], order: list[int]) -> np.ndarray:
    """Rx^(o0) Ry^(o1) Rz^(o2), where ^(o) is the o-th derivative of the factor."""
    return factors[0][order[0]] @ factors[1][order[1]] @ factors[2][order[2]]
