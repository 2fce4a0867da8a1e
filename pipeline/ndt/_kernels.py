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

from collections.abc import Iterator  # noqa: E402
from contextlib import contextmanager  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402

_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_LIMIT = _OFFSET - 1
N_CHUNKS = 64
# Below this many points a parallel kernel runs on one thread: waking the second costs more than it saves, and on a
# loaded machine it waits for it (furnished-room scans of 1800 points: 0.23 ms an evaluation on one thread, 0.97 ms
# on two with other work on the cores). The chunking is the same, so the result is too.
PARALLEL_MIN_POINTS = 5000
# score_terms' output: score, gradient (6), Hessian row-major (36), then inliers and their squared plane distances.
ROW = 1 + 6 + 36


@contextmanager
def threads_for(n_points: int) -> Iterator[None]:
    """One numba thread inside the block when n_points < PARALLEL_MIN_POINTS, else the configured count."""
    threads = numba.get_num_threads()
    if threads == 1 or n_points >= PARALLEL_MIN_POINTS:
        yield
        return
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(threads)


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


@njit(cache=True)
def group_cells(points: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """np.unique of the points' packed cell keys with return_inverse and return_counts, by hashing (a sort of
    millions of keys took a second): the cells' keys in increasing order, each point's cell row, points per cell.
    Keys pack floor(point / resolution) + 2**20 per axis in 21 bits; the caller checks the range."""
    n = points.shape[0]
    size = table_size(n)
    mask = size - 1
    table = np.full((size, 2), -1, dtype=np.int64)
    row_keys = np.empty(n, dtype=np.int64)
    inverse = np.empty(n, dtype=np.int64)
    rows = 0
    off = 1 << 20
    for i in range(n):
        cx = int(np.floor(points[i, 0] / resolution)) + off
        cy = int(np.floor(points[i, 1] / resolution)) + off
        cz = int(np.floor(points[i, 2] / resolution)) + off
        key = (cx << 42) | (cy << 21) | cz
        s = _slot(cx, cy, cz, mask)
        while table[s, 0] != -1 and table[s, 0] != key:
            s = (s + 1) & mask
        if table[s, 0] == -1:
            table[s, 0] = key
            table[s, 1] = rows
            row_keys[rows] = key
            rows += 1
        inverse[i] = table[s, 1]
    order = np.argsort(row_keys[:rows])
    rank = np.empty(rows, dtype=np.int64)
    for r in range(rows):
        rank[order[r]] = r
    counts = np.zeros(rows, dtype=np.int64)
    for i in range(n):
        inverse[i] = rank[inverse[i]]
        counts[inverse[i]] += 1
    return row_keys[:rows][order], inverse, counts


@njit(cache=True)
def grouped_sums(points: np.ndarray, inverse: np.ndarray, rows: int) -> np.ndarray:
    """Per group (rows, 3) the sum of its points, added in point order (as np.bincount with weights)."""
    out = np.zeros((rows, 3))
    for i in range(points.shape[0]):
        r = inverse[i]
        out[r, 0] += points[i, 0]
        out[r, 1] += points[i, 1]
        out[r, 2] += points[i, 2]
    return out


@njit(cache=True)
def grouped_moments(points: np.ndarray, inverse: np.ndarray, means: np.ndarray) -> np.ndarray:
    """Per group (rows, 3, 3) the sum of (p - mean)(p - mean)^T, added in point order."""
    out = np.zeros((means.shape[0], 3, 3))
    for i in range(points.shape[0]):
        r = inverse[i]
        e0, e1, e2 = points[i, 0] - means[r, 0], points[i, 1] - means[r, 1], points[i, 2] - means[r, 2]
        out[r, 0, 0] += e0 * e0
        out[r, 0, 1] += e0 * e1
        out[r, 0, 2] += e0 * e2
        out[r, 1, 1] += e1 * e1
        out[r, 1, 2] += e1 * e2
        out[r, 2, 2] += e2 * e2
    for r in range(means.shape[0]):
        out[r, 1, 0], out[r, 2, 0], out[r, 2, 1] = out[r, 0, 1], out[r, 0, 2], out[r, 1, 2]
    return out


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
    """Centroid of the points in each leaf-sized cell (in order of first appearance), dropping non-finite points
    and points outside [min_range, max_range] of the sensor origin (Ouster reports misses as 0, 0, 0)."""
    sums = voxel_sums(points, np.zeros(0), leaf, min_r2, max_r2)
    out = np.empty((sums.shape[0], 3))
    for r in range(sums.shape[0]):
        out[r, 0] = sums[r, 0] / sums[r, 4]
        out[r, 1] = sums[r, 1] / sums[r, 4]
        out[r, 2] = sums[r, 2] / sums[r, 4]
    return out


@njit(cache=True)
def voxel_sums(points: np.ndarray, times: np.ndarray, leaf: float, min_r2: float, max_r2: float) -> np.ndarray:
    """Per leaf-sized cell (in order of first appearance) the sums of x, y, z and of the points' times (0 without
    times) and the point count (M, 5), over the finite points within [min_range, max_range] of the origin.

    Each table slot holds its key and row side by side, and each row its sums and count, so a point costs two
    cache misses rather than four (a scan's table is megabytes)."""
    n = points.shape[0]
    timed = times.shape[0] == n
    size = table_size(n)
    mask = size - 1
    table = np.full((size, 2), -1, dtype=np.int64)
    acc = np.empty((n, 5))
    rows = 0
    last_key, last_row = -1, -1
    inv = 1.0 / leaf
    for i in range(n):
        x, y, z = float(points[i, 0]), float(points[i, 1]), float(points[i, 2])
        r2 = x * x + y * y + z * z
        if not (r2 >= min_r2 and r2 <= max_r2 and r2 >= 1e-12 and r2 < np.inf):  # false for NaN and inf too
            continue
        ix, iy, iz = int(np.floor(x * inv)), int(np.floor(y * inv)), int(np.floor(z * inv))
        if not _in_range(ix, iy, iz):
            continue
        key = _pack(ix, iy, iz)
        if key == last_key:  # a lidar's consecutive points often share a cell
            r = last_row
        else:
            s = _slot(ix, iy, iz, mask)
            while table[s, 0] != -1 and table[s, 0] != key:
                s = (s + 1) & mask
            if table[s, 0] == -1:
                table[s, 0] = key
                table[s, 1] = rows
                for k in range(5):
                    acc[rows, k] = 0.0
                rows += 1
            r = table[s, 1]
            last_key, last_row = key, r
        acc[r, 0] += x
        acc[r, 1] += y
        acc[r, 2] += z
        if timed:
            acc[r, 3] += float(times[i])
        acc[r, 4] += 1.0
    return acc[:rows].copy()


@njit(cache=True)
def newton_direction(gradient: np.ndarray, hessian: np.ndarray) -> np.ndarray:
    """Solution d of (-H) d = g with the eigenvalues of -H replaced by their magnitudes, floored at 1e-9 of the
    largest (registration.newton_direction)."""
    eigval, eigvec = np.linalg.eigh(-hessian)
    mags = np.abs(eigval)
    floor = max(mags.max(), 1e-12) * 1e-9
    coef = (eigvec.T @ gradient) / np.maximum(mags, floor)
    return eigvec @ coef


@njit(cache=True)
def moved_centroids(sums: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """(M, 3) centroids of voxel_sums' cells after their points moved by velocity * time."""
    out = np.empty((sums.shape[0], 3))
    for r in range(sums.shape[0]):
        for k in range(3):
            out[r, k] = (sums[r, k] + velocity[k] * sums[r, 3]) / sums[r, 4]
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


@njit(cache=True, inline="always")
def _mul3(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@njit(cache=True)
def pose_derivatives(base_rot: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """base_rot @ R(angles) with R = Rx(roll) Ry(pitch) Rz(yaw) (PCL's convention), and base_rot times its
    first derivatives d/d(angle_k) (3, 3, 3) and second derivatives d2/d(angle_j)d(angle_k) (9, 3, 3), index
    3 j + k (Magnusson 2009, eqs. 6.19 and 6.21): precomputed once per evaluation, so the per-point work is
    only matrix-vector products."""
    # factors[axis, order]: the elementary rotation about `axis` and its first and second derivative
    factors = np.zeros((3, 3, 3, 3))
    for axis in range(3):
        c, s = np.cos(angles[axis]), np.sin(angles[axis])
        i, j = (1, 2) if axis == 0 else ((2, 0) if axis == 1 else (0, 1))
        k = 3 - i - j
        factors[axis, 0, k, k] = 1.0
        factors[axis, 0, i, i], factors[axis, 0, i, j], factors[axis, 0, j, i], factors[axis, 0, j, j] = c, -s, s, c
        factors[axis, 1, i, i], factors[axis, 1, i, j], factors[axis, 1, j, i], factors[axis, 1, j, j] = -s, -c, c, -s
        factors[axis, 2, i, i], factors[axis, 2, i, j], factors[axis, 2, j, i], factors[axis, 2, j, j] = -c, s, -s, -c
    rot = np.empty((3, 3))
    d_rot = np.empty((3, 3, 3))
    dd_rot = np.empty((9, 3, 3))
    tmp, tmp2 = np.empty((3, 3)), np.empty((3, 3))
    for q in range(13):  # q 0: R; 1-3: dR/d(angle_k); 4-12: the second derivatives 3 j + k
        o0, o1, o2 = 0, 0, 0
        if 1 <= q <= 3:
            o0, o1, o2 = int(q == 1), int(q == 2), int(q == 3)
        elif q >= 4:
            j, k = (q - 4) // 3, (q - 4) % 3
            o0, o1, o2 = int(j == 0) + int(k == 0), int(j == 1) + int(k == 1), int(j == 2) + int(k == 2)
        _mul3(base_rot, factors[0, o0], tmp)
        _mul3(tmp, factors[1, o1], tmp2)
        target = rot if q == 0 else (d_rot[q - 1] if q <= 3 else dd_rot[q - 4])
        _mul3(tmp2, factors[2, o2], target)
    return rot, d_rot, dd_rot


# Per-chunk sums of score_terms, in this order: score, inliers, their squared plane distances; the gradient's
# translation part (3); sum of g x^T (3 x 3, g = d(score)/dy of a point, x the point in the sensor frame); the
# Hessian's translation block (6: upper triangle), translation-rotation block (3 x 3) and the rotation block's
# first-derivative part (6: upper triangle). The rotation parts of the gradient and the second-derivative part of
# the Hessian are linear in g x^T, so they are formed once from its sum instead of per point.
_SUMS = 36


@njit(cache=True, parallel=True, fastmath=True)
def score_terms(
    points: np.ndarray,
    base_rot: np.ndarray,
    base_trans: np.ndarray,
    p: np.ndarray,
    keys: np.ndarray,
    values: np.ndarray,
    starts: np.ndarray,
    members: np.ndarray,
    cells: np.ndarray,
    inv_res: float,
    radius2: float,
    d1: float,
    d2: float,
    inlier_m2: float,
    want_hessian: bool,
) -> np.ndarray:
    """The NDT score at the increments p (map-frame translation, sensor-frame Euler angles applied to the base
    pose) with its gradient and Hessian (Magnusson 2009, eqs. 6.10-6.13), and the fitness statistics, in one
    pass over the points: [score, gradient (6), Hessian (6 x 6, row-major, symmetric), inliers, sum of squared
    point-to-plane distances of the inliers].

    cells (M, 12) per map cell: mean (3), inverse covariance (upper triangle: 00 01 02 11 12 22), normal (3).
    A scan point x maps to y = rot @ x + trans. A point is an inlier when its smallest Mahalanobis distance to
    a neighbour cell is below sqrt(inlier_m2); its residual is the distance along that cell's normal (smallest
    eigenvector). The score's derivatives in y are summed over the point's cells first and carried to the six
    parameters once per point (y is linear in the translation, dy/d(angle_k) = d_rot[k] @ x). Everything per
    point is in scalars (no stores in the loop for the compiler to order loads around). Per-chunk sums are added
    in chunk order, so the result does not depend on the thread count."""
    rot, d_rot, dd_rot = pose_derivatives(base_rot, p[3:])
    trans = base_trans + p[:3]
    n = points.shape[0]
    sums = np.zeros((N_CHUNKS, _SUMS))
    for c in prange(N_CHUNKS):
        score, inliers, plane_sq = 0.0, 0.0, 0.0
        gt0, gt1, gt2 = 0.0, 0.0, 0.0
        gx00, gx01, gx02, gx10, gx11, gx12, gx20, gx21, gx22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        tt00, tt01, tt02, tt11, tt12, tt22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        tr00, tr01, tr02, tr10, tr11, tr12, tr20, tr21, tr22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        rr00, rr01, rr02, rr11, rr12, rr22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for i in range(c * n // N_CHUNKS, (c + 1) * n // N_CHUNKS):
            x0, x1, x2 = float(points[i, 0]), float(points[i, 1]), float(points[i, 2])
            y0, y1, y2 = _transform(rot, trans, x0, x1, x2)
            row = lookup(keys, values, int(np.floor(y0 * inv_res)), int(np.floor(y1 * inv_res)),
                         int(np.floor(y2 * inv_res)))
            if row < 0:
                continue
            contributed = False
            best = inlier_m2
            best_plane = 0.0
            g0, g1, g2 = 0.0, 0.0, 0.0  # d(score)/dy summed over the point's cells
            h00, h01, h02, h11, h12, h22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0  # and d2(score)/dy2
            for member in range(starts[row], starts[row + 1]):
                idx = members[member]
                e0 = y0 - cells[idx, 0]
                e1 = y1 - cells[idx, 1]
                e2 = y2 - cells[idx, 2]
                if radius2 > 0.0 and e0 * e0 + e1 * e1 + e2 * e2 > radius2:
                    continue
                i00, i01, i02 = cells[idx, 3], cells[idx, 4], cells[idx, 5]
                i11, i12, i22 = cells[idx, 6], cells[idx, 7], cells[idx, 8]
                q0 = i00 * e0 + i01 * e1 + i02 * e2
                q1 = i01 * e0 + i11 * e1 + i12 * e2
                q2 = i02 * e0 + i12 * e1 + i22 * e2
                m2 = e0 * q0 + e1 * q1 + e2 * q2
                if m2 < best:
                    best = m2
                    best_plane = e0 * cells[idx, 9] + e1 * cells[idx, 10] + e2 * cells[idx, 11]
                half = 0.5 * d2 * m2
                if half > 40.0:  # exp(-40) ~ 4e-18: no contribution worth the work
                    continue
                contributed = True
                ex = np.exp(-half)
                score += -d1 * ex
                f = d1 * d2 * ex
                g0 += f * q0
                g1 += f * q1
                g2 += f * q2
                if want_hessian:
                    fd = -d2 * f
                    h00 += f * i00 + fd * q0 * q0
                    h01 += f * i01 + fd * q0 * q1
                    h02 += f * i02 + fd * q0 * q2
                    h11 += f * i11 + fd * q1 * q1
                    h12 += f * i12 + fd * q1 * q2
                    h22 += f * i22 + fd * q2 * q2
            if best < inlier_m2:
                inliers += 1.0
                plane_sq += best_plane * best_plane
            if not contributed:
                continue
            v00 = d_rot[0, 0, 0] * x0 + d_rot[0, 0, 1] * x1 + d_rot[0, 0, 2] * x2
            v01 = d_rot[0, 1, 0] * x0 + d_rot[0, 1, 1] * x1 + d_rot[0, 1, 2] * x2
            v02 = d_rot[0, 2, 0] * x0 + d_rot[0, 2, 1] * x1 + d_rot[0, 2, 2] * x2
            v10 = d_rot[1, 0, 0] * x0 + d_rot[1, 0, 1] * x1 + d_rot[1, 0, 2] * x2
            v11 = d_rot[1, 1, 0] * x0 + d_rot[1, 1, 1] * x1 + d_rot[1, 1, 2] * x2
            v12 = d_rot[1, 2, 0] * x0 + d_rot[1, 2, 1] * x1 + d_rot[1, 2, 2] * x2
            v20 = d_rot[2, 0, 0] * x0 + d_rot[2, 0, 1] * x1 + d_rot[2, 0, 2] * x2
            v21 = d_rot[2, 1, 0] * x0 + d_rot[2, 1, 1] * x1 + d_rot[2, 1, 2] * x2
            v22 = d_rot[2, 2, 0] * x0 + d_rot[2, 2, 1] * x1 + d_rot[2, 2, 2] * x2
            gt0 += g0
            gt1 += g1
            gt2 += g2
            gx00 += g0 * x0
            gx01 += g0 * x1
            gx02 += g0 * x2
            gx10 += g1 * x0
            gx11 += g1 * x1
            gx12 += g1 * x2
            gx20 += g2 * x0
            gx21 += g2 * x1
            gx22 += g2 * x2
            if not want_hessian:
                continue
            tt00 += h00
            tt01 += h01
            tt02 += h02
            tt11 += h11
            tt12 += h12
            tt22 += h22
            hv00 = h00 * v00 + h01 * v01 + h02 * v02
            hv01 = h01 * v00 + h11 * v01 + h12 * v02
            hv02 = h02 * v00 + h12 * v01 + h22 * v02
            hv10 = h00 * v10 + h01 * v11 + h02 * v12
            hv11 = h01 * v10 + h11 * v11 + h12 * v12
            hv12 = h02 * v10 + h12 * v11 + h22 * v12
            hv20 = h00 * v20 + h01 * v21 + h02 * v22
            hv21 = h01 * v20 + h11 * v21 + h12 * v22
            hv22 = h02 * v20 + h12 * v21 + h22 * v22
            tr00 += hv00
            tr01 += hv10
            tr02 += hv20
            tr10 += hv01
            tr11 += hv11
            tr12 += hv21
            tr20 += hv02
            tr21 += hv12
            tr22 += hv22
            rr00 += v00 * hv00 + v01 * hv01 + v02 * hv02
            rr01 += v00 * hv10 + v01 * hv11 + v02 * hv12
            rr02 += v00 * hv20 + v01 * hv21 + v02 * hv22
            rr11 += v10 * hv10 + v11 * hv11 + v12 * hv12
            rr12 += v10 * hv20 + v11 * hv21 + v12 * hv22
            rr22 += v20 * hv20 + v21 * hv21 + v22 * hv22
        chunk = (
            score, inliers, plane_sq, gt0, gt1, gt2, gx00, gx01, gx02, gx10, gx11, gx12, gx20, gx21, gx22,
            tt00, tt01, tt02, tt11, tt12, tt22, tr00, tr01, tr02, tr10, tr11, tr12, tr20, tr21, tr22,
            rr00, rr01, rr02, rr11, rr12, rr22,
        )
        for r in range(_SUMS):
            sums[c, r] = chunk[r]
    return _assemble(sums, d_rot, dd_rot, want_hessian)


@njit(cache=True)
def _assemble(sums: np.ndarray, d_rot: np.ndarray, dd_rot: np.ndarray, want_hessian: bool) -> np.ndarray:
    """score_terms' output from its per-chunk sums (added in chunk order); the Hessian stays 0 unless wanted."""
    t = np.zeros(_SUMS)
    for c in range(sums.shape[0]):
        for r in range(_SUMS):
            t[r] += sums[c, r]
    out = np.zeros(ROW + 2)
    out[0], out[ROW], out[ROW + 1] = t[0], t[1], t[2]
    gx = t[6:15].reshape(3, 3)
    hess = out[7:ROW].reshape(6, 6)
    sym = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    for a in range(3):
        out[1 + a] = t[3 + a]
    for k in range(3):
        s = 0.0
        for a in range(3):
            for b in range(3):
                s += d_rot[k, a, b] * gx[a, b]
        out[4 + k] = s
    if not want_hessian:
        return out
    for m in range(6):
        a, b = sym[m]
        hess[a, b] = t[15 + m]
        hess[b, a] = t[15 + m]
        j, k = sym[m]
        second = 0.0
        for u in range(3):
            for w in range(3):
                second += dd_rot[3 * j + k, u, w] * gx[u, w]
        hess[3 + j, 3 + k] = t[30 + m] + second
        hess[3 + k, 3 + j] = t[30 + m] + second
    for a in range(3):
        for k in range(3):
            hess[a, 3 + k] = t[21 + 3 * a + k]
            hess[3 + k, a] = t[21 + 3 * a + k]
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


@njit(cache=True)
def _interp3(xp: np.ndarray, fp: np.ndarray, x: float) -> tuple:
    """np.interp of the three columns of fp at x (clamped at the ends)."""
    n = xp.shape[0]
    if x <= xp[0]:
        return fp[0, 0], fp[0, 1], fp[0, 2]
    if x >= xp[n - 1]:
        return fp[n - 1, 0], fp[n - 1, 1], fp[n - 1, 2]
    j = np.searchsorted(xp, x, side="right") - 1
    w = (x - xp[j]) / (xp[j + 1] - xp[j])
    return (fp[j, 0] + w * (fp[j + 1, 0] - fp[j, 0]), fp[j, 1] + w * (fp[j + 1, 1] - fp[j, 1]),
            fp[j, 2] + w * (fp[j + 1, 2] - fp[j, 2]))


@njit(cache=True)
def gyro_rotate(points: np.ndarray, times: np.ndarray, stamp: float, gyro_stamps: np.ndarray,
                integral: np.ndarray) -> np.ndarray:  # fmt: skip
    """Each point x measured at stamp + times[i] rotated into the lidar's frame at `stamp`: exp([r_i]) x, r_i the
    gyro's integrated rotation from stamp to stamp + times[i] (first order: the rotation within a sweep is under a
    few degrees, where the neglected commutator is below 1e-4 rad), linearly interpolated between its samples.

    A spinning lidar has one time per column, so the rotation matrix of a time is memoised (a direct-mapped cache
    keyed by the time itself: the result is the same function of the time whether cached or not); 0, 0, 0 (a
    miss) stays one."""
    n = points.shape[0]
    out = np.empty((n, 3))
    size = 4096
    memo_t = np.full(size, np.nan)
    memo = np.empty((size, 9))
    b0, b1, b2 = _interp3(gyro_stamps, integral, stamp)
    for i in range(n):
        x0, x1, x2 = float(points[i, 0]), float(points[i, 1]), float(points[i, 2])
        if x0 == 0.0 and x1 == 0.0 and x2 == 0.0:
            out[i, 0], out[i, 1], out[i, 2] = 0.0, 0.0, 0.0
            continue
        t = float(times[i])
        slot = (int(t * 1e9) * 2654435761) & (size - 1)
        if memo_t[slot] != t:
            a0, a1, a2 = _interp3(gyro_stamps, integral, stamp + t)
            _rotation_matrix(a0 - b0, a1 - b1, a2 - b2, memo[slot])
            memo_t[slot] = t
        m = memo[slot]
        out[i, 0] = m[0] * x0 + m[1] * x1 + m[2] * x2
        out[i, 1] = m[3] * x0 + m[4] * x1 + m[5] * x2
        out[i, 2] = m[6] * x0 + m[7] * x1 + m[8] * x2
    return out


@njit(cache=True, inline="always")
def _rotation_matrix(ax: float, ay: float, az: float, m: np.ndarray) -> None:
    """exp([a]) (Rodrigues), row-major into m (9,)."""
    theta = np.sqrt(ax * ax + ay * ay + az * az)
    if theta <= 1e-12:
        m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8] = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        return
    kx, ky, kz = ax / theta, ay / theta, az / theta
    c, s = np.cos(theta), np.sin(theta)
    u = 1.0 - c
    m[0], m[1], m[2] = c + kx * kx * u, kx * ky * u - kz * s, kx * kz * u + ky * s
    m[3], m[4], m[5] = ky * kx * u + kz * s, c + ky * ky * u, ky * kz * u - kx * s
    m[6], m[7], m[8] = kz * kx * u - ky * s, kz * ky * u + kx * s, c + kz * kz * u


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
