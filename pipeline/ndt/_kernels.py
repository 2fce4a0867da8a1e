"""Compiled inner loops of NDT: a voxel hash table, the scan voxel filter, the score with its
gradient and Hessian, and the fitness statistics.

Everything here is numba-compiled with cache=True so the JIT cost is paid once per machine.
The hash table is open addressing with linear probing over packed integer cell coordinates;
an empty slot holds key -1. Reductions over points are split into a fixed number of chunks
(independent of the thread count) so results are bit-identical however many threads run."""

from __future__ import annotations

import os

# GNU OpenMP (numba's threading layer here, as open3d's TBB is too old for numba) spins idle
# threads by default; on a machine shared with other work that makes 2 threads 5x slower than 1.
# Must be set before the first parallel kernel starts the thread pool.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402

_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_LIMIT = _OFFSET - 1
N_CHUNKS = 64
# Layout of one chunk's reduction row: score, gradient (6), Hessian row-major (36).
ROW = 1 + 6 + 36


@njit(cache=True, inline="always")
def _pack(ix: int, iy: int, iz: int) -> int:
    return ((ix + _OFFSET) << (2 * _BITS)) | ((iy + _OFFSET) << _BITS) | (iz + _OFFSET)


@njit(cache=True, inline="always")
def _slot(ix: int, iy: int, iz: int, mask: int) -> int:
    h = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791)
    return h & mask


@njit(cache=True, inline="always")
def _in_range(ix: int, iy: int, iz: int) -> bool:
    return abs(ix) < _LIMIT and abs(iy) < _LIMIT and abs(iz) < _LIMIT


@njit(cache=True)
def table_size(n: int) -> int:
    size = 16
    while size < 2 * n:
        size *= 2
    return size


@njit(cache=True)
def build_table(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hash table from unique integer cell coordinates (n, 3) to their row index."""
    size = table_size(cells.shape[0])
    mask = size - 1
    keys = np.full(size, -1, dtype=np.int64)
    values = np.full(size, -1, dtype=np.int32)
    for i in range(cells.shape[0]):
        ix, iy, iz = cells[i, 0], cells[i, 1], cells[i, 2]
        key = _pack(ix, iy, iz)
        s = _slot(ix, iy, iz, mask)
        while keys[s] != -1 and keys[s] != key:
            s = (s + 1) & mask
        keys[s] = key
        values[s] = i
    return keys, values


@njit(cache=True, inline="always")
def lookup(keys: np.ndarray, values: np.ndarray, ix: int, iy: int, iz: int) -> int:
    if not _in_range(ix, iy, iz):
        return -1
    mask = keys.shape[0] - 1
    key = _pack(ix, iy, iz)
    s = _slot(ix, iy, iz, mask)
    while True:
        k = keys[s]
        if k == key:
            return values[s]
        if k == -1:
            return -1
        s = (s + 1) & mask


@njit(cache=True)
def voxel_downsample(points: np.ndarray, leaf: float, min_r2: float, max_r2: float) -> np.ndarray:
    """Centroid of the points in each leaf-sized cell, dropping non-finite points and points
    outside [min_range, max_range] of the sensor origin (Ouster reports misses as 0, 0, 0)."""
    n = points.shape[0]
    size = table_size(n)
    mask = size - 1
    keys = np.full(size, -1, dtype=np.int64)
    slot_row = np.full(size, -1, dtype=np.int64)
    sums = np.zeros((n, 3))
    counts = np.zeros(n, dtype=np.int64)
    rows = 0
    inv = 1.0 / leaf
    for i in range(n):
        x, y, z = float(points[i, 0]), float(points[i, 1]), float(points[i, 2])
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            continue
        r2 = x * x + y * y + z * z
        if r2 < min_r2 or r2 > max_r2 or r2 < 1e-12:
            continue
        ix, iy, iz = int(np.floor(x * inv)), int(np.floor(y * inv)), int(np.floor(z * inv))
        if not _in_range(ix, iy, iz):
            continue
        key = _pack(ix, iy, iz)
        s = _slot(ix, iy, iz, mask)
        while keys[s] != -1 and keys[s] != key:
            s = (s + 1) & mask
        if keys[s] == -1:
            keys[s] = key
            slot_row[s] = rows
            rows += 1
        r = slot_row[s]
        sums[r, 0] += x
        sums[r, 1] += y
        sums[r, 2] += z
        counts[r] += 1
    out = np.empty((rows, 3))
    for r in range(rows):
        out[r, 0] = sums[r, 0] / counts[r]
        out[r, 1] = sums[r, 1] / counts[r]
        out[r, 2] = sums[r, 2] / counts[r]
    return out


@njit(cache=True)
def filter_range(points: np.ndarray, min_r2: float, max_r2: float) -> np.ndarray:
    keep = np.zeros(points.shape[0], dtype=np.bool_)
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        r2 = x * x + y * y + z * z
        keep[i] = np.isfinite(r2) and r2 >= min_r2 and r2 <= max_r2 and r2 >= 1e-12
    return points[keep].astype(np.float64)


@njit(cache=True, inline="always")
def _transform(m: np.ndarray, t: np.ndarray, x0: float, x1: float, x2: float) -> tuple:
    return (
        m[0, 0] * x0 + m[0, 1] * x1 + m[0, 2] * x2 + t[0],
        m[1, 0] * x0 + m[1, 1] * x1 + m[1, 2] * x2 + t[1],
        m[2, 0] * x0 + m[2, 1] * x1 + m[2, 2] * x2 + t[2],
    )


@njit(cache=True, parallel=True, fastmath=True)
def derivatives(
    points: np.ndarray,
    rot: np.ndarray,
    trans: np.ndarray,
    d_rot: np.ndarray,
    dd_rot: np.ndarray,
    keys: np.ndarray,
    values: np.ndarray,
    starts: np.ndarray,
    members: np.ndarray,
    means: np.ndarray,
    icovs: np.ndarray,
    inv_res: float,
    radius2: float,
    d1: float,
    d2: float,
    want_hessian: bool,
) -> np.ndarray:
    """Per-chunk sums of the NDT score, its gradient and Hessian (Magnusson 2009, eqs. 6.10-6.13).

    A scan point x maps to y = rot @ x + trans. The parameters are a translation increment in
    the map frame and three Euler-angle increments applied in the sensor frame; d_rot[k] is
    d(rot)/d(angle_k) and dd_rot[3*j+k] the second derivative, precomputed once per evaluation
    so that the per-point work is only matrix-vector products."""
    n = points.shape[0]
    out = np.zeros((N_CHUNKS, ROW))
    for c in prange(N_CHUNKS):
        acc = np.zeros(ROW)
        v = np.empty((3, 3))
        g = np.empty(3)  # sum over the point's cells of d(score)/dy
        hy = np.empty((3, 3))  # and of d2(score)/dy2
        hv = np.empty((3, 3))
        q = np.empty(3)
        for i in range(c * n // N_CHUNKS, (c + 1) * n // N_CHUNKS):
            x0, x1, x2 = points[i, 0], points[i, 1], points[i, 2]
            y0, y1, y2 = _transform(rot, trans, x0, x1, x2)
            row = lookup(keys, values, int(np.floor(y0 * inv_res)), int(np.floor(y1 * inv_res)),
                         int(np.floor(y2 * inv_res)))
            if row < 0:
                continue
            # The score's derivatives in y are summed over the point's cells first and carried to the six
            # parameters once per point (y is linear in the translation, dy/d(angle_k) = v[k]): per cell only
            # 3 + 6 sums instead of the 6 + 21 of the parameter-space gradient and Hessian.
            contributed = False
            for a in range(3):
                g[a] = 0.0
                for b in range(3):
                    hy[a, b] = 0.0
            for member in range(starts[row], starts[row + 1]):
                idx = members[member]
                e0 = y0 - means[idx, 0]
                e1 = y1 - means[idx, 1]
                e2 = y2 - means[idx, 2]
                if radius2 > 0.0 and e0 * e0 + e1 * e1 + e2 * e2 > radius2:
                    continue
                ic = icovs[idx]
                q[0] = ic[0, 0] * e0 + ic[0, 1] * e1 + ic[0, 2] * e2
                q[1] = ic[1, 0] * e0 + ic[1, 1] * e1 + ic[1, 2] * e2
                q[2] = ic[2, 0] * e0 + ic[2, 1] * e1 + ic[2, 2] * e2
                half = 0.5 * d2 * (e0 * q[0] + e1 * q[1] + e2 * q[2])
                if half > 40.0:  # exp(-40) ~ 4e-18: no contribution worth the work
                    continue
                contributed = True
                ex = np.exp(-half)
                acc[0] += -d1 * ex
                f = d1 * d2 * ex
                for a in range(3):
                    g[a] += f * q[a]
                if want_hessian:
                    for a in range(3):
                        for b in range(a, 3):
                            hy[a, b] += f * (-d2 * q[a] * q[b] + ic[a, b])
            if not contributed:
                continue
            for k in range(3):
                for a in range(3):
                    v[k, a] = d_rot[k, a, 0] * x0 + d_rot[k, a, 1] * x1 + d_rot[k, a, 2] * x2
            for a in range(3):
                acc[1 + a] += g[a]
            for k in range(3):
                acc[4 + k] += g[0] * v[k, 0] + g[1] * v[k, 1] + g[2] * v[k, 2]
            if not want_hessian:
                continue
            for a in range(3):
                for b in range(a):
                    hy[a, b] = hy[b, a]
            for k in range(3):  # hv[k] = hy @ v[k]
                for a in range(3):
                    hv[k, a] = hy[a, 0] * v[k, 0] + hy[a, 1] * v[k, 1] + hy[a, 2] * v[k, 2]
            h = 7
            for a in range(3):
                for b in range(a, 3):
                    acc[h + 6 * a + b] += hy[a, b]
                for k in range(3):
                    acc[h + 6 * a + 3 + k] += hv[k, a]
            for j in range(3):
                for k in range(j, 3):
                    jk = 3 * j + k
                    second = 0.0
                    for a in range(3):
                        second += g[a] * (dd_rot[jk, a, 0] * x0 + dd_rot[jk, a, 1] * x1 + dd_rot[jk, a, 2] * x2)
                    cross = v[j, 0] * hv[k, 0] + v[j, 1] * hv[k, 1] + v[j, 2] * hv[k, 2]
                    acc[h + 6 * (3 + j) + 3 + k] += cross + second
        for r in range(ROW):
            out[c, r] = acc[r]
    return out


@njit(cache=True, parallel=True, fastmath=True)
def fitness_stats(
    points: np.ndarray,
    rot: np.ndarray,
    trans: np.ndarray,
    keys: np.ndarray,
    values: np.ndarray,
    starts: np.ndarray,
    members: np.ndarray,
    means: np.ndarray,
    icovs: np.ndarray,
    normals: np.ndarray,
    inv_res: float,
    radius2: float,
    inlier_m2: float,
) -> np.ndarray:
    """Per chunk: inlier count, sum of squared point-to-plane distances of inliers.

    A point is an inlier when its smallest Mahalanobis distance to a neighbour cell is below
    sqrt(inlier_m2); its residual is the distance along that cell's normal (smallest eigenvector)."""
    n = points.shape[0]
    out = np.zeros((N_CHUNKS, 2))
    for c in prange(N_CHUNKS):
        inliers = 0.0
        sq = 0.0
        for i in range(c * n // N_CHUNKS, (c + 1) * n // N_CHUNKS):
            y0, y1, y2 = _transform(rot, trans, points[i, 0], points[i, 1], points[i, 2])
            best = inlier_m2
            best_plane = 0.0
            found = False
            row = lookup(keys, values, int(np.floor(y0 * inv_res)), int(np.floor(y1 * inv_res)),
                         int(np.floor(y2 * inv_res)))
            if row < 0:
                continue
            for member in range(starts[row], starts[row + 1]):
                idx = members[member]
                e0 = y0 - means[idx, 0]
                e1 = y1 - means[idx, 1]
                e2 = y2 - means[idx, 2]
                if radius2 > 0.0 and e0 * e0 + e1 * e1 + e2 * e2 > radius2:
                    continue
                ic = icovs[idx]
                m2 = (
                    e0 * (ic[0, 0] * e0 + ic[0, 1] * e1 + ic[0, 2] * e2)
                    + e1 * (ic[1, 0] * e0 + ic[1, 1] * e1 + ic[1, 2] * e2)
                    + e2 * (ic[2, 0] * e0 + ic[2, 1] * e1 + ic[2, 2] * e2)
                )
                if m2 < best:
                    best = m2
                    best_plane = e0 * normals[idx, 0] + e1 * normals[idx, 1] + e2 * normals[idx, 2]
                    found = True
            if found:
                inliers += 1.0
                sq += best_plane * best_plane
        out[c, 0] = inliers
        out[c, 1] = sq
    return out


@njit(cache=True, parallel=True)
def deskew(points: np.ndarray, times: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Points measured at `times` (s after the scan stamp) moved into the sensor frame at the
    stamp, for a constant body twist (vx, vy, vz, wx, wy, wz): x' = exp([w] t) x + v t."""
    n = points.shape[0]
    out = np.empty((n, 3))
    for i in prange(n):
        t = times[i]
        _deskew_one(points, out, i, twist[3] * t, twist[4] * t, twist[5] * t, twist[0] * t, twist[1] * t,
                    twist[2] * t)
    return out


@njit(cache=True, parallel=True)
def deskew_rotations(points: np.ndarray, times: np.ndarray, rotvecs: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """As deskew, with each point's own rotation (N, 3) rotation vectors, e.g. integrated from a gyro, and a
    constant velocity: x' = exp([r_i]) x + v t."""
    n = points.shape[0]
    out = np.empty((n, 3))
    for i in prange(n):
        t = times[i]
        _deskew_one(points, out, i, rotvecs[i, 0], rotvecs[i, 1], rotvecs[i, 2], velocity[0] * t, velocity[1] * t,
                    velocity[2] * t)
    return out


@njit(cache=True, inline="always")
def _deskew_one(points: np.ndarray, out: np.ndarray, i: int, ax: float, ay: float, az: float, tx: float, ty: float,
                tz: float) -> None:  # fmt: skip
    x0, x1, x2 = float(points[i, 0]), float(points[i, 1]), float(points[i, 2])
    if x0 == 0.0 and x1 == 0.0 and x2 == 0.0:  # an organised cloud's "no return": it must stay one
        out[i, 0], out[i, 1], out[i, 2] = 0.0, 0.0, 0.0
        return
    theta = np.sqrt(ax * ax + ay * ay + az * az)
    if theta > 1e-12:
        kx, ky, kz = ax / theta, ay / theta, az / theta
        c, s = np.cos(theta), np.sin(theta)
        dot = kx * x0 + ky * x1 + kz * x2
        cx, cy, cz = ky * x2 - kz * x1, kz * x0 - kx * x2, kx * x1 - ky * x0
        x0, x1, x2 = (x0 * c + cx * s + kx * dot * (1 - c), x1 * c + cy * s + ky * dot * (1 - c),
                      x2 * c + cz * s + kz * dot * (1 - c))
    out[i, 0] = x0 + tx
    out[i, 1] = x1 + ty
    out[i, 2] = x2 + tz
