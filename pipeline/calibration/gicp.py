"""Joint generalised-ICP of one sensor against the OS0 over several still moments.

A single extrinsic E (sensor -> base_link) must explain every moment at once, so the Gauss-Newton
system of each moment is summed before solving: one moment with a degenerate view (a corridor)
is then held by the others, which per-moment registration followed by averaging cannot do."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import small_gicp


@dataclass(frozen=True)
class GicpStage:
    """One coarse-to-fine level: voxel size for downsampling and the correspondence gate (m)."""

    voxel: float
    max_distance: float
    iterations: int = 30


DEFAULT_STAGES = (GicpStage(0.15, 0.6), GicpStage(0.08, 0.25), GicpStage(0.04, 0.1), GicpStage(0.02, 0.05))


@dataclass
class Prepared:
    points: np.ndarray  # (N, 3)
    covs: np.ndarray  # (N, 3, 3)
    tree: small_gicp.KdTree


def prepare(points: np.ndarray, voxel: float, neighbours: int = 12, threads: int = 2) -> Prepared:
    cloud, tree = small_gicp.preprocess_points(
        np.ascontiguousarray(points, dtype=np.float64), downsampling_resolution=voxel,
        num_neighbors=neighbours, num_threads=threads,
    )
    covs = np.asarray(cloud.covs())[:, :3, :3]
    return Prepared(np.asarray(cloud.points())[:, :3].copy(), covs, tree)


def _skew(p: np.ndarray) -> np.ndarray:
    s = np.zeros((len(p), 3, 3))
    s[:, 0, 1], s[:, 0, 2] = -p[:, 2], p[:, 1]
    s[:, 1, 0], s[:, 1, 2] = p[:, 2], -p[:, 0]
    s[:, 2, 0], s[:, 2, 1] = -p[:, 1], p[:, 0]
    return s


def _exp_se3(delta: np.ndarray) -> np.ndarray:
    """exp of a left perturbation (omega, v); first-order in v is enough for small steps."""
    omega, v = delta[:3], delta[3:]
    angle = np.linalg.norm(omega)
    k = _skew(omega[None])[0]
    if angle < 1e-12:
        r = np.eye(3) + k
    else:
        r = np.eye(3) + np.sin(angle) / angle * k + (1 - np.cos(angle)) / angle**2 * k @ k
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, v
    return m


def _normal_equations(
    target: Prepared, source: Prepared, e: np.ndarray, gate: float, threads: int
) -> tuple[np.ndarray, np.ndarray, float, int]:
    p = source.points @ e[:3, :3].T + e[:3, 3]
    idx, sq = small_gicp.KdTree.batch_nearest_neighbor_search(target.tree, p, num_threads=threads)
    idx, sq = np.asarray(idx), np.asarray(sq)
    ok = (idx >= 0) & (sq < gate * gate)
    if ok.sum() < 10:
        return np.zeros((6, 6)), np.zeros(6), 0.0, 0
    p, q = p[ok], target.points[idx[ok]]
    rot = e[:3, :3]
    m = target.covs[idx[ok]] + rot @ source.covs[ok] @ rot.T + 1e-6 * np.eye(3)
    w = np.linalg.inv(m)
    r = q - p
    j = np.concatenate([_skew(p), np.broadcast_to(-np.eye(3), (len(p), 3, 3))], axis=2)  # (n, 3, 6)
    jtw = np.einsum("nki,nkl->nil", j, w)
    h = np.einsum("nil,nlj->ij", jtw, j)
    g = np.einsum("nil,nl->i", jtw, r)
    cost = float(np.einsum("ni,nij,nj->", r, w, r))
    return h, g, cost, int(ok.sum())


def joint_gicp(
    targets: list[np.ndarray],
    sources: list[np.ndarray],
    initial: np.ndarray,
    stages: tuple[GicpStage, ...] = DEFAULT_STAGES,
    threads: int = 2,
) -> np.ndarray:
    """The E minimising the summed GICP cost of E @ sources[k] against targets[k], coarse to fine."""
    e = initial.copy()
    for stage in stages:
        pairs = [(prepare(t, stage.voxel, threads=threads), prepare(s, stage.voxel, threads=threads))
                 for t, s in zip(targets, sources, strict=True)]
        for _ in range(stage.iterations):
            h, g = np.zeros((6, 6)), np.zeros(6)
            for target, source in pairs:
                hk, gk, _, _ = _normal_equations(target, source, e, stage.max_distance, threads)
                h += hk
                g += gk
            if not h.any():
                break
            delta = -np.linalg.solve(h + 1e-9 * np.eye(6), g)
            e = _exp_se3(delta) @ e
            if np.linalg.norm(delta[:3]) < 1e-7 and np.linalg.norm(delta[3:]) < 1e-6:
                break
    return e
