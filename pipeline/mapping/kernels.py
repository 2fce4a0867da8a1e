"""Compiled inner loops of the prior-map stages (numba, cache=True: compiled once per machine). The parallel
loops give each point its own answer, so results do not depend on the number of threads.

`PointGrid` answers "is a point of the set closer than r" (r <= its cell edge) exactly, as a k-d tree would, on
cells sorted by one packed int64 key: the 3x3x3 cells around a query are found by binary search, and since
neighbouring cells along z have consecutive keys, the 3 of one (x, y) column by one search. (A nearest-distance or
k-nearest search on such a grid was slower than scipy's k-d tree on these maps, whose density varies by orders of
magnitude between Avia surfaces and distant OS0 returns.)"""

from __future__ import annotations

import os
from dataclasses import dataclass

# as in pipeline.ndt._kernels: idle OpenMP threads sleep instead of spinning on a shared machine
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402


@dataclass(frozen=True)
class PointGrid:
    """`points` sorted by cell; the points of cell `keys[i]` are points[starts[i]:starts[i + 1]]."""

    cell: float
    base: np.ndarray  # (3,) int64, the lowest cell minus a one-cell margin
    span: np.ndarray  # (3,) int64, cells per axis (margins included)
    keys: np.ndarray  # (M,) int64, sorted, one per occupied cell
    starts: np.ndarray  # (M + 1,) int64
    points: np.ndarray  # (N, 3) float64
    order: np.ndarray  # (N,) int64, points[i] is the input's point order[i]

    @classmethod
    def of(cls, points: np.ndarray, cell: float) -> PointGrid:
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if len(points) == 0:
            empty = np.zeros(0, dtype=np.int64)
            return cls(cell, np.zeros(3, np.int64), np.ones(3, np.int64), empty, np.zeros(1, np.int64), points, empty)
        cells = np.floor(points / cell).astype(np.int64)
        base = cells.min(axis=0) - 1
        span = cells.max(axis=0) - base + 2
        c = cells - base
        keys = (c[:, 0] * span[1] + c[:, 1]) * span[2] + c[:, 2]
        order = np.argsort(keys, kind="stable")
        keys = keys[order]
        first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        starts = np.append(first, len(keys)).astype(np.int64)
        return cls(cell, base, span, keys[first], starts, np.ascontiguousarray(points[order]), order)

    def any_within(self, queries: np.ndarray, radius: float) -> np.ndarray:
        """Per query: is some point closer than `radius` (<= the cell edge)?"""
        return _near(*self._args(queries), radius, True)

    def touches(self, queries: np.ndarray) -> np.ndarray:
        """Per query: does its cell or one of the 26 around it hold a point? (True for every query closer than
        one cell edge to a point, and for some up to 2 * sqrt(3) edges away: no distances computed.)"""
        return _near(*self._args(queries), 0.0, False)

    def _args(self, queries: np.ndarray) -> tuple[np.ndarray, ...]:
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        return q, self.points, self.keys, self.starts, self.base, self.span, np.float64(self.cell)


@njit(cache=True, inline="always")
def _cell_of(q: np.ndarray, cell: float, base: np.ndarray) -> tuple[int, int, int]:
    return (int(np.floor(q[0] / cell)) - base[0], int(np.floor(q[1] / cell)) - base[1],
            int(np.floor(q[2] / cell)) - base[2])  # fmt: skip


@njit(cache=True, inline="always")
def _column(keys: np.ndarray, span: np.ndarray, x: int, y: int, z0: int, z1: int) -> tuple[int, int]:
    """Index range into `keys` of the occupied cells (x, y, z0..z1), empty outside the grid."""
    if x < 0 or y < 0 or x >= span[0] or y >= span[1]:
        return 0, 0
    z0 = max(z0, 0)
    z1 = min(z1, span[2] - 1)
    if z0 > z1:
        return 0, 0
    head = (x * span[1] + y) * span[2]
    a = np.searchsorted(keys, head + z0)
    b = a
    while b < len(keys) and keys[b] <= head + z1:
        b += 1
    return a, b


@njit(cache=True, inline="always")
def _close(q: np.ndarray, points: np.ndarray, start: int, stop: int, r2: float) -> bool:
    for p in range(start, stop):
        ex, ey, ez = points[p, 0] - q[0], points[p, 1] - q[1], points[p, 2] - q[2]
        if ex * ex + ey * ey + ez * ez < r2:
            return True
    return False


@njit(cache=True, parallel=True)
def _near(queries: np.ndarray, points: np.ndarray, keys: np.ndarray, starts: np.ndarray, base: np.ndarray,
          span: np.ndarray, cell: float, radius: float, exact: bool) -> np.ndarray:  # fmt: skip
    """Per query: a point closer than `radius` (`exact`), or merely an occupied cell among the 27 around it."""
    out = np.zeros(len(queries), dtype=np.bool_)
    r2 = radius * radius
    for i in prange(len(queries)):
        cx, cy, cz = _cell_of(queries[i], cell, base)
        found = False
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                if not found:
                    a, b = _column(keys, span, cx + dx, cy + dy, cz - 1, cz + 1)
                    if b > a:
                        found = not exact or _close(queries[i], points, starts[a], starts[b], r2)
        out[i] = found
    return out


@njit(cache=True, parallel=True)
def block_sums(keys: np.ndarray, cells: np.ndarray, first: np.ndarray, second: np.ndarray, cell: float,
               span: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Per occupied cell (sorted `keys`, integer `cells` in the keys' frame) the count, sum of offsets and sum of
    outer products of the points of its 3x3x3 block, relative to its own centre, from the per-cell moments
    `first` ([count, sum of offsets from the cell centre]) and `second` (sum of their outer products)."""
    m = len(keys)
    n = np.zeros(m)
    s1 = np.zeros((m, 3))
    ss = np.zeros((m, 3, 3))
    for i in prange(m):  # each cell's sums in the same order whatever the threads: bit-identical
        d = np.empty(3)
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                for oz in range(-1, 2):
                    x, y, z = cells[i, 0] + ox, cells[i, 1] + oy, cells[i, 2] + oz
                    if x < 0 or y < 0 or z < 0 or x >= span[0] or y >= span[1] or z >= span[2]:
                        continue
                    key = (x * span[1] + y) * span[2] + z
                    j = np.searchsorted(keys, key)
                    if j >= m or keys[j] != key:
                        continue
                    d[0], d[1], d[2] = ox * cell, oy * cell, oz * cell
                    cnt = first[j, 0]
                    n[i] += cnt
                    for a in range(3):
                        s1[i, a] += first[j, 1 + a] + cnt * d[a]
                    for a in range(3):
                        for b in range(3):
                            ss[i, a, b] += (second[j, a, b] + first[j, 1 + a] * d[b] + d[a] * first[j, 1 + b]
                                            + cnt * (d[a] * d[b]))  # fmt: skip
    return n, s1, ss


@njit(cache=True)
def project(points: np.ndarray, inverse: np.ndarray, centre: np.ndarray, normal: np.ndarray,
            use: np.ndarray) -> np.ndarray:  # fmt: skip
    """Each point moved along its cell's normal onto its cell's plane where the cell is `use`d."""
    out = points.copy()
    for p in range(len(points)):
        c = inverse[p]
        if not use[c]:
            continue
        offset = 0.0
        for a in range(3):
            offset += (points[p, a] - centre[c, a]) * normal[c, a]
        for a in range(3):
            out[p, a] = points[p, a] - offset * normal[c, a]
    return out


@njit(cache=True)
def range_image(xyz: np.ndarray, el_bins: int, az_bins: int) -> tuple[np.ndarray, float, float]:
    """Nearest range per (elevation, azimuth) bin of a scan in its sensor frame, the lowest elevation and the
    elevation step (the returns' elevation span over `el_bins`)."""
    n = len(xyz)
    r = np.empty(n)
    az = np.empty(n)
    el = np.empty(n)
    for i in range(n):
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        r[i] = np.sqrt(x * x + y * y + z * z)
        az[i] = np.arctan2(y, x)
        el[i] = np.arctan2(z, np.hypot(x, y))
    return _nearest_per_bin(r, az, el, el_bins, az_bins)


@njit(cache=True)
def _nearest_per_bin(r: np.ndarray, az: np.ndarray, el: np.ndarray, el_bins: int,
                     az_bins: int) -> tuple[np.ndarray, float, float]:  # fmt: skip
    """The nearest range per bin of returns at (range, azimuth, elevation), the bins spanning their elevations."""
    n = len(r)
    low, high = (el.min(), el.max()) if n else (-0.1, 0.1)
    step = max(high - low, 1e-6) / el_bins
    image = np.full((el_bins, az_bins), np.inf, dtype=np.float32)
    for i in range(n):
        row, col = _bin(az[i], el[i], low, step, el_bins, az_bins)
        value = np.float32(r[i])
        if value < image[min(row, el_bins - 1), col]:
            image[min(row, el_bins - 1), col] = value
    return image, low, step


@njit(cache=True, inline="always")
def _bin(az: float, el: float, low: float, step: float, el_bins: int, az_bins: int) -> tuple[int, int]:
    col = int(np.floor((az + np.pi) / (2 * np.pi) * az_bins)) % az_bins
    row = max(int(np.floor((el - low) / step)), 0)
    return min(row, el_bins), col


@njit(cache=True, inline="always")
def _in_view(px: float, py: float, pz: float, origin: np.ndarray, rotation: np.ndarray, el_low: float,
             el_step: float, el_bins: int, az_bins: int) -> tuple[float, float, int, int]:  # fmt: skip
    """A map point's range and elevation from a range image's sensor (origin, rotation: sensor -> map) and its
    (row, col) bin (row el_bins when above the image)."""
    px, py, pz = px - origin[0], py - origin[1], pz - origin[2]
    x = px * rotation[0, 0] + py * rotation[1, 0] + pz * rotation[2, 0]
    y = px * rotation[0, 1] + py * rotation[1, 1] + pz * rotation[2, 1]
    z = px * rotation[0, 2] + py * rotation[1, 2] + pz * rotation[2, 2]
    r = np.sqrt(x * x + y * y + z * z)
    el = np.arctan2(z, np.hypot(x, y))
    row, col = _bin(np.arctan2(y, x), el, el_low, el_step, el_bins, az_bins)
    return r, el, row, col


@njit(cache=True, parallel=True)
def carve_votes(centres: np.ndarray, origin: np.ndarray, rotation: np.ndarray, image: np.ndarray,
                nearest_around: np.ndarray, el_low: float, el_step: float, margin_m: float, margin_per_m: float,
                max_range: float, free: np.ndarray, hit: np.ndarray) -> None:  # fmt: skip
    """Adds one range image's votes per cell centre: seen through (`free`: the nearest return around its bin,
    `nearest_around`, came from beyond it), a surface seen there (`hit`: its own bin's return)."""
    el_bins, az_bins = image.shape
    for i in prange(len(centres)):
        r, el, row, col = _in_view(centres[i, 0], centres[i, 1], centres[i, 2], origin, rotation, el_low, el_step,
                                   el_bins, az_bins)  # fmt: skip
        if el < el_low or r > max_range:
            continue
        if row >= el_bins:
            continue
        measured = np.float64(image[row, col])
        if not np.isfinite(measured):
            continue
        margin = margin_m + margin_per_m * r
        if nearest_around[row, col] > r + margin:
            free[i] += 1
        if abs(measured - r) <= margin:
            hit[i] += 1


@njit(cache=True)
def transform(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """`points` (N, 3) carried by the 4x4 `pose` (numpy's matmul of an (N, 3) by a 3x3 took 12 ms of CPU for an
    OS0 frame, mostly BLAS threads)."""
    out = np.empty((len(points), 3))
    for i in range(len(points)):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for a in range(3):
            out[i, a] = pose[a, 0] * x + pose[a, 1] * y + pose[a, 2] * z + pose[a, 3]
    return out


@njit(cache=True)
def finite_returns(x: np.ndarray, y: np.ndarray, z: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float64 coordinates and (N,) float64 times of the returns that are finite and not all zero, from a
    cloud's (strided) field arrays, in one pass instead of numpy's six."""
    n = len(x)
    keep = np.empty(n, dtype=np.bool_)
    count = 0
    for i in range(n):
        a, b, c = np.float64(x[i]), np.float64(y[i]), np.float64(z[i])
        keep[i] = np.isfinite(a) and np.isfinite(b) and np.isfinite(c) and abs(a) + abs(b) + abs(c) > 0
        count += keep[i]
    xyz = np.empty((count, 3))
    times = np.empty(count)
    j = 0
    for i in range(n):
        if keep[i]:
            xyz[j, 0], xyz[j, 1], xyz[j, 2] = x[i], y[i], z[i]
            times[j] = t[i]
            j += 1
    return xyz, times


@njit(cache=True)
def cell_moments(points: np.ndarray, inverse: np.ndarray, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per cell ([count, sum of offsets from its centre] (M, 4), sum of their outer products (M, 3, 3)) of the
    points, each in cell inverse[i] with centre centres[inverse[i]]; summed in point order, as np.bincount."""
    m = len(centres)
    first = np.zeros((m, 4))
    second = np.zeros((m, 3, 3))
    local = np.empty(3)
    for i in range(len(points)):
        c = inverse[i]
        for a in range(3):
            local[a] = points[i, a] - centres[c, a]
        first[c, 0] += 1.0
        for a in range(3):
            first[c, 1 + a] += local[a]
            for b in range(a, 3):
                second[c, a, b] += local[a] * local[b]
    for a in range(3):
        for b in range(a):
            second[:, a, b] = second[:, b, a]
    return first, second


@njit(cache=True)
def behind_neighbours(r2: np.ndarray, valid: np.ndarray, height: int, width: int, reach: int, margin_m: float,
                      margin_per_m: float, nearer_share: float, keep_similar: int = 0) -> np.ndarray:  # fmt: skip
    """Per return of an organised scan (`r2`: squared ranges, row-major height x width) whether at least
    `nearer_share` of the valid returns within `reach` columns of it on its own row (the same beam, the next
    azimuths; at least one) are nearer by more than margin_m + margin_per_m * range: a return behind what the
    beams beside it hit, as a mirror ghost behind a glass pane (the pane and the wall behind it all around it, now
    and then another ghost; at a window to nothing only the pane and other ghosts return). Unless at least
    `keep_similar` (0: no such exemption) of the 6 returns of the beams above and below it (this azimuth and the
    next ones) are within that margin of its range: a surface seen through a gap goes on along the next beams, a
    ghost among the pane's returns is alone there (its own row's neighbours are what found it behind)."""
    behind = np.zeros(height * width, dtype=np.bool_)
    for row in range(height):
        base = row * width
        for col in range(width):
            i = base + col
            if not valid[i]:
                continue
            r = np.sqrt(r2[i])
            limit = r - margin_m - margin_per_m * r
            seen = 0
            nearer = 0
            for dc in range(-reach, reach + 1):
                j = base + (col + dc) % width  # a spinning lidar's row wraps around
                if dc == 0 or not valid[j]:
                    continue
                seen += 1
                if np.sqrt(r2[j]) < limit:
                    nearer += 1
            behind[i] = nearer > 0 and nearer >= nearer_share * seen
            if behind[i] and keep_similar > 0:
                behind[i] = _similar_around(r2, valid, height, width, row, col, r, r - limit) < keep_similar
    return behind


@njit(cache=True)
def _similar_around(r2: np.ndarray, valid: np.ndarray, height: int, width: int, row: int, col: int, r: float,
                    tolerance: float) -> int:  # fmt: skip
    """How many valid returns of the beams above and below (row, col), at its azimuth and the next ones, are within
    `tolerance` of range r."""
    similar = 0
    for other in (row - 1, row + 1):
        if other < 0 or other >= height:
            continue
        for dc in range(-1, 2):
            j = other * width + (col + dc) % width
            if valid[j] and abs(np.sqrt(r2[j]) - r) <= tolerance:
                similar += 1
    return similar


@njit(cache=True)
def behind_image(points: np.ndarray, origin: np.ndarray, rotation: np.ndarray, image: np.ndarray, el_low: float,
                 el_step: float, reach: int, margin_m: float, margin_per_m: float,
                 nearer_share: float) -> np.ndarray:  # fmt: skip
    """Per map point whether at least `nearer_share` of the returns of a range image (another lidar's scan, see
    range_image) in the (2 reach + 1)^2 bins around its direction (at least one) are nearer to that lidar than
    the point by margin_m + margin_per_m * its range: a point behind what the other lidar saw all around it."""
    el_bins, az_bins = image.shape
    behind = np.zeros(len(points), dtype=np.bool_)
    for i in range(len(points)):
        r, el, row, col = _in_view(points[i, 0], points[i, 1], points[i, 2], origin, rotation, el_low, el_step,
                                   el_bins, az_bins)  # fmt: skip
        if el < el_low:
            continue
        limit = r - margin_m - margin_per_m * r
        seen = 0
        nearer = 0
        for dr in range(-reach, reach + 1):
            rr = row + dr
            if rr < 0 or rr >= el_bins:
                continue
            for dc in range(-reach, reach + 1):
                measured = image[rr, (col + dc) % az_bins]
                if not np.isfinite(measured):
                    continue
                seen += 1
                if measured < limit:
                    nearer += 1
        behind[i] = nearer > 0 and nearer >= nearer_share * seen
    return behind


@njit(cache=True)
def deskewed_range_image(x: np.ndarray, y: np.ndarray, z: np.ndarray, valid: np.ndarray, bins: np.ndarray,
                         rot: np.ndarray, trans: np.ndarray, pose: np.ndarray, el_bins: int,
                         az_bins: int) -> tuple[np.ndarray, float, float]:  # fmt: skip
    """range_image of a scan's valid returns carried to the map by their time bin's transform (rot[bins[i]],
    trans[bins[i]]) and back into the sensor frame of `pose` (sensor -> map at the stamp): the deskewed scan, in
    one pass (numpy's per-point (N, 3, 3) gather and the transforms took 20 ms of a 131k-point OS0 frame)."""
    n = x.shape[0]
    r = np.empty(n)
    az = np.empty(n)
    el = np.empty(n)
    used = 0
    for i in range(n):
        if not valid[i]:
            continue
        j = bins[i]
        x0, x1, x2 = float(x[i]), float(y[i]), float(z[i])
        w = np.empty(3)
        for a in range(3):
            w[a] = rot[j, a, 0] * x0 + rot[j, a, 1] * x1 + rot[j, a, 2] * x2 + trans[j, a] - pose[a, 3]
        sx = pose[0, 0] * w[0] + pose[1, 0] * w[1] + pose[2, 0] * w[2]
        sy = pose[0, 1] * w[0] + pose[1, 1] * w[1] + pose[2, 1] * w[2]
        sz = pose[0, 2] * w[0] + pose[1, 2] * w[1] + pose[2, 2] * w[2]
        r[used] = np.sqrt(sx * sx + sy * sy + sz * sz)
        az[used] = np.arctan2(sy, sx)
        el[used] = np.arctan2(sz, np.hypot(sx, sy))
        used += 1
    return _nearest_per_bin(r[:used], az[:used], el[:used], el_bins, az_bins)
