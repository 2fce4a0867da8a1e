"""Vectorised rotation helpers for evaluation, in plain numpy.

pipeline.geometry uses scipy, whose import alone costs ~0.4 s; `lidarbench ape` must start fast,
so the evaluation path keeps to numpy. Quaternions are x, y, z, w (TUM order).
"""

from __future__ import annotations

import numpy as np


def quaternions_to_matrices(q_xyzw: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices from (N, 4) quaternions; quaternions are normalised first
    (as evo does), a zero quaternion gives the identity."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    n = np.einsum("ij,ij->i", q, q)
    safe = n > 4.0 * np.finfo(np.float64).eps
    q = np.where(safe[:, None], q, [0.0, 0.0, 0.0, 1.0]) * np.sqrt(2.0 / np.where(safe, n, 1.0))[:, None]
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1.0 - y * y - z * z
    r[:, 0, 1] = x * y - z * w
    r[:, 0, 2] = x * z + y * w
    r[:, 1, 0] = x * y + z * w
    r[:, 1, 1] = 1.0 - x * x - z * z
    r[:, 1, 2] = y * z - x * w
    r[:, 2, 0] = x * z - y * w
    r[:, 2, 1] = y * z + x * w
    r[:, 2, 2] = 1.0 - x * x - y * y
    return r


def matrices_to_quaternions(r: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions x, y, z, w (w >= 0) from (N, 3, 3) rotation matrices."""
    r = np.asarray(r, dtype=np.float64)
    tr = np.trace(r, axis1=1, axis2=2)
    diag = np.stack([r[:, 0, 0], r[:, 1, 1], r[:, 2, 2], tr], axis=1)
    pick = np.argmax(diag, axis=1)
    q = np.empty((len(r), 4))
    # Each branch divides by the largest of |x|, |y|, |z|, |w|, so none divides by ~0.
    for k in range(4):
        m = pick == k
        if not m.any():
            continue
        rk = r[m]
        if k == 3:
            w = np.sqrt(1.0 + tr[m]) / 2.0
            q[m] = np.stack(
                [
                    (rk[:, 2, 1] - rk[:, 1, 2]) / (4 * w),
                    (rk[:, 0, 2] - rk[:, 2, 0]) / (4 * w),
                    (rk[:, 1, 0] - rk[:, 0, 1]) / (4 * w),
                    w,
                ],
                axis=1,
            )
            continue
        i, j, m3 = k, (k + 1) % 3, (k + 2) % 3
        s = np.sqrt(1.0 + rk[:, i, i] - rk[:, j, j] - rk[:, m3, m3]) * 2.0
        out = np.empty((len(rk), 4))
        out[:, i] = s / 4.0
        out[:, j] = (rk[:, j, i] + rk[:, i, j]) / s
        out[:, m3] = (rk[:, m3, i] + rk[:, i, m3]) / s
        out[:, 3] = (rk[:, m3, j] - rk[:, j, m3]) / s
        q[m] = out
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, 3:4] < 0, -q, q)


def rotation_angles(r: np.ndarray) -> np.ndarray:
    """Rotation angle in radians, in [0, pi], of each (N, 3, 3) matrix.

    atan2 of the skew and symmetric parts stays accurate near 0 and near pi, where
    arccos((trace - 1) / 2) loses half the digits."""
    sin2 = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], axis=1)
    s = np.sqrt(np.einsum("ij,ij->i", sin2, sin2)) / 2.0
    c = (np.trace(r, axis1=1, axis2=2) - 1.0) / 2.0
    return np.arctan2(s, c)


def slerp(q0: np.ndarray, q1: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation along the shorter arc, row by row; (N, 4) xyzw."""
    q0 = q0 / np.linalg.norm(q0, axis=1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=1, keepdims=True)
    d = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where(d[:, None] < 0.0, -q1, q1)
    d = np.abs(d)
    angle = np.arccos(np.clip(d, -1.0, 1.0))
    sin_angle = np.sin(angle)
    # Nearly equal rotations: the slerp weights tend to 1 - f and f; avoid 0/0.
    tiny = sin_angle < 1e-12
    safe = np.where(tiny, 1.0, sin_angle)
    w0 = np.where(tiny, 1.0 - frac, np.sin((1.0 - frac) * angle) / safe)
    w1 = np.where(tiny, frac, np.sin(frac * angle) / safe)
    out = w0[:, None] * q0 + w1[:, None] * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def transform_matrix(rotation: np.ndarray, translation: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """4x4 similarity [s R, t; 0 1]."""
    m = np.eye(4)
    m[:3, :3] = scale * rotation
    m[:3, 3] = translation
    return m
