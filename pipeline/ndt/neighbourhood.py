"""Which map cells a scan point is scored against, precomputed per query cell.

For every cell a point can fall into (the occupied cells and their surroundings) the candidate
map cells are stored contiguously (CSR layout) behind one hash lookup, so the hot loop does one
lookup per point instead of one per neighbour offset (27 for the radius search)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.ndt import _kernels
from lidarbench.pipeline.ndt.config import NeighborSearch


@dataclass(frozen=True)
class Neighbourhood:
    """keys/values: hash table from query cell to row r; members[starts[r]:starts[r + 1]] are the
    candidate map cells (rows of NdtMap.means). radius2 > 0: candidates must still pass
    |y - mean|^2 <= radius2 per point (the list holds every cell whose mean is within the radius
    of some point of the query cell)."""

    method: NeighborSearch
    keys: np.ndarray
    values: np.ndarray
    starts: np.ndarray
    members: np.ndarray
    radius2: float


def neighbor_offsets(method: NeighborSearch) -> np.ndarray:
    if method is NeighborSearch.DIRECT1:
        off = [(0, 0, 0)]
    elif method is NeighborSearch.DIRECT7:
        off = [(0, 0, 0), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    else:
        off = [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)]
    return np.asarray(off, dtype=np.int64)


def build_neighbourhood(cells: np.ndarray, means: np.ndarray, resolution: float,
                        method: NeighborSearch) -> Neighbourhood:
    offsets = neighbor_offsets(method)
    query = (cells[:, None, :] - offsets[None, :, :]).reshape(-1, 3)
    member = np.repeat(np.arange(len(cells), dtype=np.int32), len(offsets))
    radius2 = 0.0
    if method is NeighborSearch.RADIUS:
        radius2 = resolution**2
        # keep a cell for a query cell only if its mean is within the radius of the query box
        lo = query * resolution
        mu = means[member]
        gap = np.maximum(np.maximum(lo - mu, mu - (lo + resolution)), 0.0)
        keep = (gap**2).sum(axis=1) <= radius2
        query, member = query[keep], member[keep]
    off = 1 << 20
    q = query + off
    keys = (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]
    order = np.argsort(keys, kind="stable")
    keys, member = keys[order], member[order]
    unique, first = np.unique(keys, return_index=True)
    starts = np.append(first, len(keys)).astype(np.int64)
    mask = (1 << 21) - 1
    qcells = np.stack([unique >> 42, (unique >> 21) & mask, unique & mask], axis=1) - off
    table_keys, table_values = _kernels.build_table(np.ascontiguousarray(qcells))
    return Neighbourhood(method, table_keys, table_values, starts, np.ascontiguousarray(member), radius2)
