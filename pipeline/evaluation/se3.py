"""Vectorised rotation helpers for evaluation, in plain numpy.

pipeline.geometry uses scipy, whose import alone costs ~0.4 s; `lidarbench ape` must start fast,
so the evaluation path keeps to numpy. Quaternions are x, y, z, w (TUM order).
"""

from __future__ import annotations

import numpy as np


def quaternions_to_matrices(q_xyzw: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices from (N, 4) quaternions, formed as evo's quaternion_matrix forms
    them (the w, x, y, z norm as OpenBLAS's fused dot product, then q * sqrt(2 / n)); a zero
    quaternion gives the identity."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    n = fma(z, z, fma(y, y, fma(x, x, w * w)))
    safe = n >= 4.0 * np.finfo(np.float64).eps
    scale = np.sqrt(2.0 / np.where(safe, n, 1.0))
    x, y, z, w = (np.where(safe, c * scale, d) for c, d in ((x, 0.0), (y, 0.0), (z, 0.0), (w, 1.0)))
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


def so3_log_angles(r: np.ndarray) -> np.ndarray:
    """Rotation angle (radians) of each (N, 3, 3) matrix exactly as evo 1.38.1 computes it
    (``lie.so3_log_angle``: scipy's ``Rotation.from_matrix(r).as_rotvec()`` norm).

    scipy first replaces a matrix whose Gram matrix is not the identity (isclose, atol 1e-12) by its
    nearest rotation U @ Vt, then takes Shepperd's quaternion and the rotation vector's norm. KITTI
    files hold 9-digit matrices that are off by 1e-7..1e-6, so the SVD step changes their angles;
    following it keeps the numbers identical to evo's. Numpy only (scipy's import costs ~0.4 s)."""
    m = np.array(r, dtype=np.float64, copy=True)
    gram = np.matmul(m, np.swapaxes(m, 1, 2))
    # numpy.isclose semantics (rtol 1e-5) with scipy's atol of 1e-12
    close = np.abs(gram - np.eye(3)) <= 1e-12 + 1e-5 * np.abs(np.eye(3))
    fix = ~np.all(close, axis=(1, 2))
    if fix.any():
        u, _, vt = np.linalg.svd(m[fix], full_matrices=False)
        m[fix] = np.matmul(u, vt)
    q = _shepperd(m)
    q = np.where(q[:, 3:4] < 0, -q, q)
    v = np.sqrt(np.einsum("ij,ij->i", q[:, :3], q[:, :3]))
    angle = 2.0 * np.arctan2(v, q[:, 3])
    small = angle <= 1e-3
    a2 = angle * angle
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(small, 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0, angle / np.sin(angle / 2.0))
    return scale * v


def _shepperd(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of orthonormal matrices, by scipy's branch on the largest of
    the diagonal and the trace."""
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    choice = np.argmax(np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], tr], axis=1), axis=1)
    q = np.empty((len(m), 4))
    for i in range(3):
        sel = choice == i
        if not sel.any():
            continue
        j, k = (i + 1) % 3, (i + 2) % 3
        mm = m[sel]
        q[sel, i] = 1.0 - tr[sel] + 2.0 * mm[:, i, i]
        q[sel, j] = mm[:, j, i] + mm[:, i, j]
        q[sel, k] = mm[:, k, i] + mm[:, i, k]
        q[sel, 3] = mm[:, k, j] - mm[:, j, k]
    sel = choice == 3
    if sel.any():
        mm = m[sel]
        q[sel, 0] = mm[:, 2, 1] - mm[:, 1, 2]
        q[sel, 1] = mm[:, 0, 2] - mm[:, 2, 0]
        q[sel, 2] = mm[:, 1, 0] - mm[:, 0, 1]
        q[sel, 3] = 1.0 + tr[sel]
    return q / np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]


def nearest_rotations(r: np.ndarray) -> np.ndarray:
    """The closest rotation (Frobenius) to each (N, 3, 3) matrix: U @ Vt of its SVD."""
    u, _, vt = np.linalg.svd(np.asarray(r, dtype=np.float64), full_matrices=False)
    return np.matmul(u, vt)


_SPLIT = 134217729.0  # 2**27 + 1: Dekker's split of a float64 into two 26-bit halves


def fma(a: np.ndarray | float, b: np.ndarray | float, c: np.ndarray | float) -> np.ndarray:
    """a * b + c with a single rounding, emulated in float64 (Dekker's exact product, Knuth's exact
    sum). OpenBLAS computes evo's small products (4x4 @ 4x4, 3x3 @ 3) as chains of fused
    multiply-adds; repeating that keeps UTM-scale results identical to evo's to the last bit, which a
    plain a * b + c (two roundings) does not (it moves 6.7e6 m coordinates by 1 ulp, ~1e-9 m)."""
    p = np.multiply(a, b)
    sa = np.multiply(_SPLIT, a)
    a_hi = sa - (sa - a)
    a_lo = np.subtract(a, a_hi)
    sb = np.multiply(_SPLIT, b)
    b_hi = sb - (sb - b)
    b_lo = np.subtract(b, b_hi)
    product_err = ((a_hi * b_hi - p) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo
    total = p + c
    back = total - p
    sum_err = (p - (total - back)) + (c - back)
    return total + (product_err + sum_err)


def rotate(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """r @ v row by row for (N, 3, 3) or (3, 3) ``r`` and (N, 3) ``v``, rounded as OpenBLAS rounds
    the products evo forms with np.dot: fma(r2, v2, fma(r1, v1, r0 * v0)) (see ``fma``)."""
    out = np.empty((len(v), 3))
    for i in range(3):
        ri = r[..., i, :]
        out[:, i] = fma(ri[..., 2], v[:, 2], fma(ri[..., 1], v[:, 1], ri[..., 0] * v[:, 0]))
    return out


def matmul3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b for (..., 3, 3) rotations, rounded as ``rotate`` (evo multiplies 4x4 poses with np.dot;
    a rotation off by one ulp moves a 6.7e6 m coordinate by ~1e-9 m)."""
    a = np.asarray(a)
    b = np.asarray(b)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    for c in range(3):
        a0, a1, a2 = (a[..., c, k][..., None] for k in range(3))
        out[..., c, :] = fma(a2, b[..., 2, :], fma(a1, b[..., 1, :], a0 * b[..., 0, :]))
    return out


def inverse(rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R^T, -R^T t) for (N, 3, 3) rotations and (N, 3) translations, as evo's se3_inverse rounds it:
    numpy hands R^T (a transposed view of a 4x4 pose) to OpenBLAS's transposed gemv, whose fused
    chain starts with the middle term: fma(r2, t2, fma(r0, t0, r1 * t1)) (measured, bit for bit)."""
    rt = np.swapaxes(rot, -1, -2)
    out = np.empty((len(trans), 3))
    for i in range(3):
        ri = rt[..., i, :]
        out[:, i] = -fma(ri[..., 2], trans[:, 2], fma(ri[..., 0], trans[:, 0], ri[..., 1] * trans[:, 1]))
    return rt, out


def compose(ra: np.ndarray, ta: np.ndarray, rb: np.ndarray, tb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[ra ta] @ [rb tb] rounded as evo's 4x4 np.dot: ra @ tb (see ``rotate``), then + ta."""
    return matmul3(ra, rb), rotate(ra, tb) + ta


def relative(ra: np.ndarray, ta: np.ndarray, rb: np.ndarray, tb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """inv(A) @ B in evo's order (``lie.relative_se3``): the inverse first, then the product. At
    UTM-scale coordinates the two large terms cancel, so the order decides the last digits."""
    ri, ti = inverse(ra, ta)
    return compose(ri, ti, rb, tb)
