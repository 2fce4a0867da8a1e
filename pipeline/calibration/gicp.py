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


# an eigenvalue of the range-scaled system below this fraction of the largest marks an unconstrained direction
WEAK_RATIO = 2e-3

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


@dataclass(frozen=True)
class WeakDirection:
    """A direction of the extrinsic that the moments barely constrain, in base_link.

    `kind` is "translation" (unit vector, metres) or "rotation" (unit axis, radians); `sigma` is the
    standard deviation along it implied by the summed GICP information (m or deg), against `sigma_best`
    along the best-constrained direction of the same kind."""

    kind: str
    vector: tuple[float, float, float]
    sigma: float
    sigma_best: float

    def describe(self) -> str:
        unit = "cm" if self.kind == "translation" else "deg"
        scale = 100.0 if self.kind == "translation" else 1.0
        v = ", ".join(f"{c:+.2f}" for c in self.vector)
        return (f"{self.kind} along ({v}) in base_link is unconstrained by these moments: sigma "
                f"{scale * self.sigma:.2f} {unit} vs {scale * self.sigma_best:.3f} {unit} along the best direction")


@dataclass(frozen=True)
class GicpSolution:
    extrinsic: np.ndarray
    weak: tuple[WeakDirection, ...]  # held at the initial guess instead of being estimated


def joint_gicp(
    targets: list[np.ndarray],
    sources: list[np.ndarray],
    initial: np.ndarray,
    stages: tuple[GicpStage, ...] = DEFAULT_STAGES,
    threads: int = 2,
) -> np.ndarray:
    """The E minimising the summed GICP cost of E @ sources[k] against targets[k], coarse to fine."""
    return solve_joint_gicp(targets, sources, initial, stages, threads).extrinsic


def solve_joint_gicp(
    targets: list[np.ndarray],
    sources: list[np.ndarray],
    initial: np.ndarray,
    stages: tuple[GicpStage, ...] = DEFAULT_STAGES,
    threads: int = 2,
    weak_ratio: float = WEAK_RATIO,
) -> GicpSolution:
    """joint_gicp that detects directions the moments do not constrain (the eigenvalues of the summed
    Gauss-Newton system, rotation scaled by the clouds' median range) and keeps the initial guess along them
    (solution remapping, Zhang et al. 2016): a corridor seen through a narrow field of view lets the
    translation along the corridor drift by centimetres while the residuals stay small. When the first pass
    finds such directions, a second pass starts again from the guess with them held from the first stage on:
    the coarse stages had already moved the estimate along a direction only the fine ones revealed as weak
    (3.4 cm on an 8 s corridor twin)."""
    first = _solve(targets, sources, initial, stages, threads, weak_ratio, None)
    if not first.weak:
        return GicpSolution(first.extrinsic, ())
    held = _solve(targets, sources, initial, stages, threads, weak_ratio, first.held)
    return GicpSolution(held.extrinsic, first.weak)


@dataclass(frozen=True)
class _Held:
    """Directions (columns) of the 6-vector (rotation, translation) increment, in unscaled units."""

    basis: np.ndarray


@dataclass(frozen=True)
class _Pass:
    extrinsic: np.ndarray
    weak: tuple[WeakDirection, ...]
    held: _Held


def _solve(targets: list[np.ndarray], sources: list[np.ndarray], initial: np.ndarray,
           stages: tuple[GicpStage, ...], threads: int, ratio: float, held: _Held | None) -> _Pass:
    e = initial.copy()
    weak: tuple[WeakDirection, ...] = ()
    weak_basis = np.zeros((6, 0))
    for stage in stages:
        pairs = [(prepare(t, stage.voxel, threads=threads), prepare(s, stage.voxel, threads=threads))
                 for t, s in zip(targets, sources, strict=True)]
        length = _median_range(pairs, e)
        for _ in range(stage.iterations):
            h, g = np.zeros((6, 6)), np.zeros(6)
            for target, source in pairs:
                hk, gk, _, _ = _normal_equations(target, source, e, stage.max_distance, threads)
                h += hk
                g += gk
            if not h.any():
                break
            delta = _constrained_step(h, g, length, ratio, held)
            weak, weak_basis = _weak_directions(h, length, ratio)
            e = _exp_se3(delta) @ e
            if np.linalg.norm(delta[:3]) < 1e-7 and np.linalg.norm(delta[3:]) < 1e-6:
                break
    return _Pass(e, weak, _Held(weak_basis))


def _median_range(pairs: list[tuple[Prepared, Prepared]], e: np.ndarray) -> float:
    """A lever arm that puts rotation (rad) and translation (m) on one scale: the sources' median range."""
    ranges = [np.linalg.norm(s.points @ e[:3, :3].T, axis=1) for _, s in pairs if len(s.points)]
    return float(np.median(np.concatenate(ranges))) if ranges else 1.0


def _scaled(h: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """The system with rotation in rad * length (~ metres at the clouds' range), and the scaling matrix."""
    scale = np.diag([length] * 3 + [1.0] * 3)
    inv = np.linalg.inv(scale)
    return inv @ h @ inv, scale


def _constrained_step(h: np.ndarray, g: np.ndarray, length: float, ratio: float, held: _Held | None) -> np.ndarray:
    """The Gauss-Newton step in the span of the well-constrained eigen-directions of the scaled system, and
    orthogonal to the `held` directions when given."""
    hs, scale = _scaled(h, length)
    gs = np.linalg.inv(scale) @ g
    basis = np.eye(6)
    if held is not None and held.basis.shape[1]:
        w = np.linalg.qr(scale @ held.basis)[0]
        basis = np.linalg.svd(np.eye(6) - w @ w.T)[0][:, : 6 - w.shape[1]]
    values, vectors = np.linalg.eigh(basis.T @ hs @ basis)
    keep = values > ratio * max(float(np.linalg.eigvalsh(hs).max()), 1e-300)
    coeffs = np.where(keep, -(vectors.T @ (basis.T @ gs)) / np.where(keep, values, 1.0), 0.0)
    return np.linalg.inv(scale) @ (basis @ (vectors @ coeffs))


def _weak_directions(h: np.ndarray, length: float, ratio: float) -> tuple[tuple[WeakDirection, ...], np.ndarray]:
    """The weak directions, described, and as columns of unscaled (rotation, translation) increments."""
    hs, scale = _scaled(h, length)
    values, vectors = np.linalg.eigh(hs)
    best = float(values.max())
    out, columns = [], []
    for value, vector in zip(values, vectors.T, strict=True):
        if value > ratio * max(best, 1e-300):
            continue
        rot, trans = vector[:3] / length, vector[3:]
        kind, v = ("translation", trans) if np.linalg.norm(trans) >= np.linalg.norm(rot) * length else ("rotation", rot)
        v = v / max(np.linalg.norm(v), 1e-300)
        # held as the pure translation (or rotation) it mostly is: holding the coupled eigenvector let the
        # second pass move a corridor twin's Horizon 4 cm along z through a compensating rotation
        columns.append(np.concatenate([np.zeros(3), v]) if kind == "translation" else np.concatenate([v, np.zeros(3)]))
        sigma = 1.0 / np.sqrt(max(value, 1e-300))
        sigma_best = 1.0 / np.sqrt(best)
        if kind == "rotation":
            sigma, sigma_best = np.degrees(sigma / length), np.degrees(sigma_best / length)
        out.append(WeakDirection(kind, (float(v[0]), float(v[1]), float(v[2])), float(sigma), float(sigma_best)))
    return tuple(out), (np.array(columns).T if columns else np.zeros((6, 0)))
