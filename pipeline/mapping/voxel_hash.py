"""Running means of points per voxel in an open-addressing hash table (compiled): a dense map gathers every
return of a recording (23 M on a 15 s OS0 + Avia run) and sorting or factorising them in batches took 17 of the
dense map's 32 s of accumulation (pandas.factorize, hall/303); a hash insert touches each return once.

The same table serves the cell tests of the dense map and the fill (points per cell, cells near a support, views
per cell): pandas' factorisation of millions of packed keys took 1-4 s each (hall/304)."""

from __future__ import annotations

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
def _insert(keys: np.ndarray, counts: np.ndarray, sums: np.ndarray, used: int, shift: np.uint64,
            x: np.ndarray, y: np.ndarray, z: np.ndarray, valid: np.ndarray, inverse: np.ndarray, rot: np.ndarray,
            trans: np.ndarray, voxel: float) -> int:  # fmt: skip
    """Each valid point i carried by (rot[inverse[i]], trans[inverse[i]]) into the table; the number of used
    slots after."""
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
        sums[h, 0] += p0
        sums[h, 1] += p1
        sums[h, 2] += p2
    return used


@njit(cache=True)
def _rehash(keys: np.ndarray, counts: np.ndarray, sums: np.ndarray, new_keys: np.ndarray, new_counts: np.ndarray,
            new_sums: np.ndarray, shift: np.uint64) -> None:  # fmt: skip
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


class VoxelHash:
    """Per voxel of edge `voxel`: the number of points and their sum (the table doubles at half load)."""

    def __init__(self, voxel: float, capacity_bits: int = 22) -> None:
        self.voxel = float(voxel)
        self._bits = capacity_bits
        self._keys = np.full(1 << capacity_bits, _EMPTY, dtype=np.int64)
        self._counts = np.zeros(1 << capacity_bits, dtype=np.int32)
        self._sums = np.zeros((1 << capacity_bits, 3))
        self.used = 0

    def _grow_for(self, n: int) -> None:
        while 2 * (self.used + n) > len(self._keys):
            self._bits += 1
            size = 1 << self._bits
            keys = np.full(size, _EMPTY, dtype=np.int64)
            counts, sums = np.zeros(size, dtype=np.int32), np.zeros((size, 3))
            _rehash(self._keys, self._counts, self._sums, keys, counts, sums, np.uint64(64 - self._bits))
            self._keys, self._counts, self._sums = keys, counts, sums

    def add(self, xyz: tuple[np.ndarray, np.ndarray, np.ndarray], valid: np.ndarray, inverse: np.ndarray,
            rot: np.ndarray, trans: np.ndarray) -> None:  # fmt: skip
        """Points (x, y, z arrays of N, sensor frame, e.g. a cloud's fields) where `valid`, each carried into the
        map by the rotation (K, 3, 3) and translation (K, 3) of its group `inverse` (N,) (e.g. its time bin)."""
        self._grow_for(int(np.count_nonzero(valid)))
        x, y, z = (np.ascontiguousarray(c) for c in xyz)
        self.used = _insert(self._keys, self._counts, self._sums, self.used, np.uint64(64 - self._bits),
                            x, y, z, np.ascontiguousarray(valid),
                            np.ascontiguousarray(inverse, dtype=np.int64), np.ascontiguousarray(rot, dtype=np.float64),
                            np.ascontiguousarray(trans, dtype=np.float64), self.voxel)  # fmt: skip

    def means(self) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) voxel means and (M,) counts, in table order: the same points added in the same order give the
        same table, so this is deterministic without sorting the keys (6 s of a loaded machine for 16 M slots)."""
        full = np.flatnonzero(self._keys != _EMPTY)
        counts = self._counts[full]
        return self._sums[full] / counts[:, None], counts


@njit(cache=True, inline="always")
def _cell_key(x: float, y: float, z: float, cell: float) -> np.int64:
    c0 = np.int64(np.floor(x / cell)) + _HALF
    c1 = np.int64(np.floor(y / cell)) + _HALF
    c2 = np.int64(np.floor(z / cell)) + _HALF
    return (c0 << (2 * _BITS)) | (c1 << _BITS) | c2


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
def _unique_cell_keys(points: np.ndarray, cell: float, bits: int) -> np.ndarray:
    """The packed keys of the cells of edge `cell` holding `points`, in first-seen order."""
    keys = np.full(1 << bits, _EMPTY, dtype=np.int64)
    shift = np.uint64(64 - bits)
    out = np.empty(points.shape[0], dtype=np.int64)
    n = 0
    for i in range(points.shape[0]):
        key = _cell_key(points[i, 0], points[i, 1], points[i, 2], cell)
        h = _find(keys, key, shift)
        if keys[h] != key:
            keys[h] = key
            out[n] = key
            n += 1
    return out[:n]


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
