"""Running means of points per voxel in an open-addressing hash table (compiled): a dense map gathers every
return of a recording (23 M on a 15 s OS0 + Avia run) and sorting or factorising them in batches took 17 of the
dense map's 32 s of accumulation (pandas.factorize, hall/303); a hash insert touches each return once.

The same table serves the cell tests of the dense map and the fill (points per cell, cells near a support, views
per cell): pandas' factorisation of millions of packed keys took 1-4 s each (hall/304)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

_BITS = 21  # per axis of a packed voxel key: +-2^20 voxels, 10 km at 1 cm
_HALF = 1 << (_BITS - 1)
_EMPTY = -1
_GOLDEN = np.uint64(11400714819323198485)  # Fibonacci hashing: spreads the packed keys over the table


@njit(cache=True, inline="always")
def _slot(key: np.int64, shift: np.uint64) -> np.int64:
    return np.int64((np.uint64(key) * _GOLDEN) >> shift)


@njit(cache=True)
def _insert(keys: np.ndarray, counts: np.ndarray, sums: np.ndarray, last: np.ndarray, used: int, shift: np.uint64,
            x: np.ndarray, y: np.ndarray, z: np.ndarray, valid: np.ndarray, inverse: np.ndarray, rot: np.ndarray,
            trans: np.ndarray, voxel: float, observer: int) -> int:  # fmt: skip
    """Each valid point i carried by (rot[inverse[i]], trans[inverse[i]]) into the table, `observer` its
    voxel's latest; the number of used slots after."""
    for i in range(x.shape[0]):
        if not valid[i]:
            continue
        j = inverse[i]
        x0, x1, x2 = float(x[i]), float(y[i]), float(z[i])
        p0 = rot[j, 0, 0] * x0 + rot[j, 0, 1] * x1 + rot[j, 0, 2] * x2 + trans[j, 0]
        p1 = rot[j, 1, 0] * x0 + rot[j, 1, 1] * x1 + rot[j, 1, 2] * x2 + trans[j, 1]
        p2 = rot[j, 2, 0] * x0 + rot[j, 2, 1] * x1 + rot[j, 2, 2] * x2 + trans[j, 2]
        key = _cell_key(p0, p1, p2, voxel)
        h = _find(keys, key, shift)
        if keys[h] == _EMPTY:
            keys[h] = key
            used += 1
        counts[h] += 1
        last[h] = observer
        sums[h, 0] += p0
        sums[h, 1] += p1
        sums[h, 2] += p2
    return used


@njit(cache=True)
def _rehash(keys: np.ndarray, counts: np.ndarray, sums: np.ndarray, last: np.ndarray, new_keys: np.ndarray,
            new_counts: np.ndarray, new_sums: np.ndarray, new_last: np.ndarray, shift: np.uint64) -> None:  # fmt: skip
    mask = len(new_keys) - 1
    for i in range(len(keys)):
        key = keys[i]
        if key == _EMPTY:
            continue
        h = _slot(key, shift)
        while new_keys[h] != _EMPTY:
            h = (h + 1) & mask
        new_keys[h] = key
        new_counts[h] = counts[i]
        new_sums[h] = sums[i]
        new_last[h] = last[i]


class VoxelHash:
    """Per voxel of edge `voxel`: the number of points, their sum and the latest observer (a caller's index, e.g.
    of the frame) that added one (the table doubles at half load)."""

    def __init__(self, voxel: float, capacity_bits: int = 22) -> None:
        self.voxel = float(voxel)
        self._bits = capacity_bits
        self._keys = np.full(1 << capacity_bits, _EMPTY, dtype=np.int64)
        self._counts = np.zeros(1 << capacity_bits, dtype=np.int32)
        self._sums = np.zeros((1 << capacity_bits, 3))
        self._last = np.full(1 << capacity_bits, -1, dtype=np.int32)
        self.used = 0

    def _grow_for(self, n: int) -> None:
        while 2 * (self.used + n) > len(self._keys):
            self._bits += 1
            size = 1 << self._bits
            keys = np.full(size, _EMPTY, dtype=np.int64)
            counts, sums, last = np.zeros(size, dtype=np.int32), np.zeros((size, 3)), np.full(size, -1, np.int32)
            _rehash(self._keys, self._counts, self._sums, self._last, keys, counts, sums, last,
                    np.uint64(64 - self._bits))  # fmt: skip
            self._keys, self._counts, self._sums, self._last = keys, counts, sums, last

    def add(self, xyz: tuple[np.ndarray, np.ndarray, np.ndarray], valid: np.ndarray, inverse: np.ndarray,
            rot: np.ndarray, trans: np.ndarray, observer: int = -1) -> None:  # fmt: skip
        """Points (x, y, z arrays of N, sensor frame, e.g. a cloud's fields) where `valid`, each carried into the
        map by the rotation (K, 3, 3) and translation (K, 3) of its group `inverse` (N,) (e.g. its time bin), seen
        by `observer`."""
        self._grow_for(int(np.count_nonzero(valid)))
        x, y, z = (np.ascontiguousarray(c) for c in xyz)
        self.used = _insert(self._keys, self._counts, self._sums, self._last, self.used, np.uint64(64 - self._bits),
                            x, y, z, np.ascontiguousarray(valid),
                            np.ascontiguousarray(inverse, dtype=np.int64), np.ascontiguousarray(rot, dtype=np.float64),
                            np.ascontiguousarray(trans, dtype=np.float64), self.voxel, int(observer))  # fmt: skip

    def means(self) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) voxel means and (M,) counts, in table order: the same points added in the same order give the
        same table, so this is deterministic without sorting the keys (6 s of a loaded machine for 16 M slots)."""
        full = np.flatnonzero(self._keys != _EMPTY)
        counts = self._counts[full]
        return self._sums[full] / counts[:, None], counts

    def observers(self) -> np.ndarray:
        """(M,) int32 the latest observer of each voxel, in the order of `means` (-1: none given)."""
        return self._last[self._keys != _EMPTY]


@njit(cache=True, inline="always")
def _pack(c0: np.int64, c1: np.int64, c2: np.int64) -> np.int64:
    """The packed key of the cell with integer coordinates (c0, c1, c2)."""
    return ((c0 + _HALF) << (2 * _BITS)) | ((c1 + _HALF) << _BITS) | (c2 + _HALF)


@njit(cache=True, inline="always")
def _cell_key(x: float, y: float, z: float, cell: float) -> np.int64:
    return _pack(np.int64(np.floor(x / cell)), np.int64(np.floor(y / cell)), np.int64(np.floor(z / cell)))


@njit(cache=True, inline="always")
def _find(keys: np.ndarray, key: np.int64, shift: np.uint64) -> np.int64:
    """The slot holding `key`, or the empty slot where it would go."""
    mask = len(keys) - 1
    h = _slot(key, shift)
    while keys[h] != key and keys[h] != _EMPTY:
        h = (h + 1) & mask
    return h


@njit(cache=True)
def _cell_point_counts(points: np.ndarray, cell: float, bits: int) -> np.ndarray:
    """Per point the number of points in its cell of edge `cell` (a table of 2^bits slots, at least 2x the points)."""
    keys = np.full(1 << bits, _EMPTY, dtype=np.int64)
    counts = np.zeros(1 << bits, dtype=np.int64)
    shift = np.uint64(64 - bits)
    slots = np.empty(points.shape[0], dtype=np.int64)
    for i in range(points.shape[0]):
        key = _cell_key(points[i, 0], points[i, 1], points[i, 2], cell)
        h = _find(keys, key, shift)
        keys[h] = key
        counts[h] += 1
        slots[i] = h
    return counts[slots]


@njit(cache=True)
def _cell_numbers(points: np.ndarray, cell: float, bits: int) -> tuple[np.ndarray, np.ndarray]:
    """Per point the number of its cell of edge `cell` (cells numbered in first-seen order), and the cells'
    packed keys in that order."""
    keys = np.full(1 << bits, _EMPTY, dtype=np.int64)
    number = np.full(1 << bits, -1, dtype=np.int64)
    shift = np.uint64(64 - bits)
    of = np.empty(points.shape[0], dtype=np.int64)
    order = np.empty(points.shape[0], dtype=np.int64)
    n = 0
    for i in range(points.shape[0]):
        key = _cell_key(points[i, 0], points[i, 1], points[i, 2], cell)
        h = _find(keys, key, shift)
        if keys[h] != key:
            keys[h] = key
            number[h] = n
            order[n] = key
            n += 1
        of[i] = number[h]
    return of, order[:n]


@njit(cache=True)
def _unique_cell_keys(points: np.ndarray, cell: float, bits: int) -> np.ndarray:
    """The packed keys of the cells of edge `cell` holding `points`, in first-seen order."""
    return _cell_numbers(points, cell, bits)[1]


@njit(cache=True)
def _near_cells(points: np.ndarray, occupied: np.ndarray, cell: float, bits: int) -> np.ndarray:
    """Per point whether its cell is one of the `occupied` cells (packed keys) or one of the 26 around one:
    those cells dilated once into a table of 2^bits slots, then one look-up per point."""
    keys = np.full(1 << bits, _EMPTY, dtype=np.int64)
    shift = np.uint64(64 - bits)
    for centre in occupied:
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    key = centre + (dx << (2 * _BITS)) + (dy << _BITS) + dz
                    keys[_find(keys, key, shift)] = key
    near = np.empty(points.shape[0], dtype=np.bool_)
    for i in range(points.shape[0]):
        key = _cell_key(points[i, 0], points[i, 1], points[i, 2], cell)
        near[i] = keys[_find(keys, key, shift)] == key
    return near


def _table_bits(n: int) -> int:
    return max(4, int(np.ceil(np.log2(max(2 * n, 16)))))


def cell_point_counts(points: np.ndarray, cell: float) -> np.ndarray:
    """(N,) the number of `points` ((N, 3)) in each point's cell of edge `cell`."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    return _cell_point_counts(pts, float(cell), _table_bits(len(pts)))


def near_cells(points: np.ndarray, support: np.ndarray, cell: float) -> np.ndarray:
    """(N,) bool: a point of `support` is in the 3x3x3 block of cells (edge `cell`) around each of `points`."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    sup = np.ascontiguousarray(support, dtype=np.float64).reshape(-1, 3)
    occupied = _unique_cell_keys(sup, float(cell), _table_bits(len(sup)))
    return _near_cells(pts, occupied, float(cell), _table_bits(27 * len(occupied)))


@njit(cache=True)
def _views_per_point(points: np.ndarray, bounds: np.ndarray, cell: float, bits: int) -> np.ndarray:
    """Per point the number of chunks (rows bounds[k]:bounds[k+1]) with a point in its cell: each cell counts a
    chunk once, the first time that chunk reaches it."""
    keys = np.full(1 << bits, _EMPTY, dtype=np.int64)
    last = np.full(1 << bits, -1, dtype=np.int64)
    views = np.zeros(1 << bits, dtype=np.int64)
    shift = np.uint64(64 - bits)
    slots = np.empty(points.shape[0], dtype=np.int64)
    for k in range(len(bounds) - 1):
        for i in range(bounds[k], bounds[k + 1]):
            key = _cell_key(points[i, 0], points[i, 1], points[i, 2], cell)
            h = _find(keys, key, shift)
            keys[h] = key
            if last[h] != k:
                last[h] = k
                views[h] += 1
            slots[i] = h
    return views[slots]


def views_per_point(chunks: list[np.ndarray], cell: float) -> tuple[np.ndarray, np.ndarray]:
    """(the chunks' points stacked (N, 3), per point how many chunks reach its cell of edge `cell`)."""
    points = np.ascontiguousarray(np.concatenate(chunks), dtype=np.float64).reshape(-1, 3)
    bounds = np.cumsum([0] + [len(c) for c in chunks]).astype(np.int64)
    return points, _views_per_point(points, bounds, float(cell), _table_bits(len(points)))


@njit(cache=True)
def _key_table(cells: np.ndarray, bits: int) -> np.ndarray:
    """Packed cell keys in a table of 2^bits slots."""
    keys = np.full(1 << bits, _EMPTY, dtype=np.int64)
    shift = np.uint64(64 - bits)
    for key in cells:
        keys[_find(keys, key, shift)] = key
    return keys


@njit(cache=True, parallel=True)
def _sight_blocked(targets: np.ndarray, origins: np.ndarray, keys: np.ndarray, bits: int, cell: float,
                   slack: float, margin: float) -> np.ndarray:  # fmt: skip
    """Per target whether a half-cell march from its origin meets an occupied cell (`keys`) before the last
    `slack` share of the way and `margin` m."""
    shift = np.uint64(64 - bits)
    step = 0.5 * cell
    blocked = np.zeros(targets.shape[0], dtype=np.bool_)
    for i in prange(targets.shape[0]):  # each line on its own: the same answer whatever the threads
        d0, d1, d2 = targets[i, 0] - origins[i, 0], targets[i, 1] - origins[i, 1], targets[i, 2] - origins[i, 2]
        length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        stop = length * (1.0 - slack) - margin
        k = 1
        while k * step < stop:
            t = k * step / length
            key = _cell_key(origins[i, 0] + t * d0, origins[i, 1] + t * d1, origins[i, 2] + t * d2, cell)
            if keys[_find(keys, key, shift)] == key:
                blocked[i] = True
                break
            k += 1
    return blocked


def sight_blocked(targets: np.ndarray, origins: np.ndarray, occluders: np.ndarray, cell: float, slack: float,
                  margin: float) -> np.ndarray:  # fmt: skip
    """(N,) bool: the straight line from origins[i] to targets[i] passes through a cell (edge `cell`) holding one
    of `occluders` before it comes within `slack` * its length + `margin` of the target (where the target's own
    surface, seen at a slant, shares the line's cells)."""
    pts = np.ascontiguousarray(targets, dtype=np.float64).reshape(-1, 3)
    occ = np.ascontiguousarray(occluders, dtype=np.float64).reshape(-1, 3)
    # a table of the distinct cells only: the march's look-ups are random, and a smaller table stays in cache
    cells = _unique_cell_keys(occ, float(cell), _table_bits(len(occ)))
    bits = _table_bits(len(cells))
    keys = _key_table(cells, bits)
    return _sight_blocked(pts, np.ascontiguousarray(origins, dtype=np.float64).reshape(-1, 3), keys, bits,
                          float(cell), float(slack), float(margin))  # fmt: skip


@njit(cache=True)
def _cell_moments(points: np.ndarray, cell: float, bits: int) -> tuple[np.ndarray, np.ndarray]:
    """Per point its cell's number (`_cell_numbers`), and per cell the number of points, their sums x, y, z and
    the sums of their products xx, xy, xz, yy, yz, zz (C, 10)."""
    of, order = _cell_numbers(points, cell, bits)
    moments = np.zeros((len(order), 10))
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        m = moments[of[i]]
        m[0] += 1.0
        m[1] += x
        m[2] += y
        m[3] += z
        m[4] += x * x
        m[5] += x * y
        m[6] += x * z
        m[7] += y * y
        m[8] += y * z
        m[9] += z * z
    return of, moments


@dataclass(frozen=True)
class CellPlanes:
    """The plane through each occupied cell of a point set: per point its cell's index (`of`), per cell the number
    of points, their centroid (C, 3), the principal axes (C, 3, 3; columns, least variance first: the normal) and
    the variances along them (C, 3)."""

    of: np.ndarray
    counts: np.ndarray
    centres: np.ndarray
    axes: np.ndarray
    variances: np.ndarray

    @property
    def normals(self) -> np.ndarray:
        return np.ascontiguousarray(self.axes[:, :, 0])

    @property
    def flatness(self) -> np.ndarray:
        """The least variance over the sum of the three."""
        return self.variances[:, 0] / np.maximum(self.variances.sum(axis=1), 1e-12)

    def subset(self, keep: np.ndarray) -> CellPlanes:
        """Only the cells where `keep` (C,) bool; the points of the others get the index -1."""
        renumber = np.cumsum(keep) - 1
        renumber[~keep] = -1
        return CellPlanes(renumber[self.of], self.counts[keep], self.centres[keep], self.axes[keep],
                          self.variances[keep])  # fmt: skip


def cell_planes(points: np.ndarray, cell: float) -> CellPlanes:
    """The plane through the points (N, 3) of each occupied cell of edge `cell`."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    of, moments = _cell_moments(pts, float(cell), _table_bits(len(pts)))
    counts, products = moments[:, 0], moments[:, 4:]
    centre = moments[:, 1:4] / np.maximum(counts, 1.0)[:, None]
    cov = np.empty((len(counts), 3, 3))
    for k, (a, b) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        cov[:, a, b] = cov[:, b, a] = products[:, k] / np.maximum(counts, 1.0) - centre[:, a] * centre[:, b]
    values, vectors = np.linalg.eigh(cov)
    return CellPlanes(of, counts, centre, vectors, np.clip(values, 0.0, None))


@njit(cache=True)
def _index_table(centres: np.ndarray, cell: float, bits: int) -> tuple[np.ndarray, np.ndarray]:
    """The cells (edge `cell`) of `centres` in a table of 2^bits slots, and per slot the index of its centre."""
    keys = np.full(1 << bits, _EMPTY, dtype=np.int64)
    index = np.full(1 << bits, -1, dtype=np.int64)
    shift = np.uint64(64 - bits)
    for i in range(centres.shape[0]):
        key = _cell_key(centres[i, 0], centres[i, 1], centres[i, 2], cell)
        h = _find(keys, key, shift)
        keys[h] = key
        index[h] = i
    return keys, index


@njit(cache=True, inline="always")
def _crosses(ox: float, oy: float, oz: float, cx: float, cy: float, cz: float, q: np.ndarray, axes: np.ndarray,
             half: np.ndarray, min_behind: float) -> bool:  # fmt: skip
    """Whether the line o -> c crosses the patch (centre q, axes[:, 0] its normal, half[k] its half-width along
    axes[:, k]; the ellipse through the corners of that rectangle, as a patch's in-plane axes are arbitrary when
    its spread is even) with c at least min_behind beyond its plane."""
    so = (ox - q[0]) * axes[0, 0] + (oy - q[1]) * axes[1, 0] + (oz - q[2]) * axes[2, 0]
    sc = (cx - q[0]) * axes[0, 0] + (cy - q[1]) * axes[1, 0] + (cz - q[2]) * axes[2, 0]
    if so * sc >= 0.0 or abs(sc) < min_behind:
        return False
    t = so / (so - sc)
    d0, d1, d2 = ox + t * (cx - ox) - q[0], oy + t * (cy - oy) - q[1], oz + t * (cz - oz) - q[2]
    u = (d0 * axes[0, 1] + d1 * axes[1, 1] + d2 * axes[2, 1]) / half[1]
    v = (d0 * axes[0, 2] + d1 * axes[1, 2] + d2 * axes[2, 2]) / half[2]
    return u * u + v * v <= 2.0


@njit(cache=True, inline="always")
def _first_crossing(t_next: np.ndarray) -> int:
    """The axis whose next cell face the line meets first."""
    a = 0
    if t_next[1] < t_next[a]:
        a = 1
    if t_next[2] < t_next[a]:
        a = 2
    return a


@njit(cache=True, parallel=True)
def _through_planes(targets: np.ndarray, origins: np.ndarray, keys: np.ndarray, index: np.ndarray, bits: int,
                    centres: np.ndarray, axes: np.ndarray, half: np.ndarray, cell: float, min_behind: float,
                    end_margin: float, max_range: float) -> np.ndarray:  # fmt: skip
    """Per target (at most max_range from its origin) whether its line from origins[i] crosses one of the patches
    (centres, axes, half-extents, one per cell of edge `cell`) in the cells the line passes (every one, in order:
    a 3D digital differential analyser), the target min_behind or more beyond it."""
    shift = np.uint64(64 - bits)
    out = np.zeros(targets.shape[0], dtype=np.bool_)
    for i in prange(targets.shape[0]):  # each line on its own: the same answer whatever the threads
        o, c = origins[i], targets[i]
        length = np.sqrt((c[0] - o[0]) ** 2 + (c[1] - o[1]) ** 2 + (c[2] - o[2]) ** 2)
        if length > max_range or length <= end_margin:
            continue
        t_end = (length - end_margin) / length  # the line's parameter from 0 at o to 1 at c
        at, step = np.empty(3, dtype=np.int64), np.zeros(3, dtype=np.int64)
        t_next, t_delta = np.full(3, np.inf), np.full(3, np.inf)
        for a in range(3):
            span = c[a] - o[a]
            at[a] = np.int64(np.floor(o[a] / cell))
            if span != 0.0:
                step[a] = 1 if span > 0 else -1
                t_next[a] = ((at[a] + (span > 0)) * cell - o[a]) / span
                t_delta[a] = cell / abs(span)
        t = 0.0
        while t < t_end and not out[i]:
            key = _pack(at[0], at[1], at[2])
            h = _find(keys, key, shift)
            if keys[h] == key:
                p = index[h]
                out[i] = _crosses(o[0], o[1], o[2], c[0], c[1], c[2], centres[p], axes[p], half[p], min_behind)
            a = _first_crossing(t_next)
            t = t_next[a]
            at[a] += step[a]
            t_next[a] += t_delta[a]
    return out


def through_planes(targets: np.ndarray, origins: np.ndarray, patches: CellPlanes, cell: float, min_behind: float,
                   end_margin: float, max_range: float = np.inf, edge: float = 0.0) -> np.ndarray:  # fmt: skip
    """(N,) bool: the straight line from origins[i] to targets[i] (at most `max_range` long) crosses one of the
    planar `patches` (one per cell of edge `cell`; each as wide along its axes as its points spread, sqrt(3)
    standard deviations: a uniformly filled patch's half-width, plus `edge` m) before the last `end_margin` m of
    the line, with the target `min_behind` m or more beyond the patch's plane."""
    pts = np.ascontiguousarray(targets, dtype=np.float64).reshape(-1, 3)
    centres = np.ascontiguousarray(patches.centres, dtype=np.float64).reshape(-1, 3)
    bits = _table_bits(len(centres))
    keys, index = _index_table(centres, float(cell), bits)
    half = np.ascontiguousarray(np.sqrt(3.0 * patches.variances) + edge)
    return _through_planes(pts, np.ascontiguousarray(origins, dtype=np.float64).reshape(-1, 3), keys, index, bits,
                           centres, np.ascontiguousarray(patches.axes, dtype=np.float64), half, float(cell),
                           float(min_behind), float(end_margin), float(max_range))  # fmt: skip
