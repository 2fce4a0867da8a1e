"""P2D-NDT scan-to-map registration: Newton's method on the NDT score with a More-Thuente line
search (Magnusson 2009, Algorithm 2)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.ndt import _kernels
from lidarbench.pipeline.ndt.config import NdtConfig
from lidarbench.pipeline.ndt.line_search import LineSearchResult, more_thuente
from lidarbench.pipeline.ndt.neighbourhood import Neighbourhood
from lidarbench.pipeline.ndt.voxel_map import NdtMap

# Newton steps shorter than this fraction of config.step_size (a 6-vector of metres and radians) are taken by
# backtracking instead of a More-Thuente line search
ENDGAME = 0.1
# Mahalanobis distance (squared) below which a scan point counts as explained by a map cell:
# the 99 % quantile of chi-square with 3 degrees of freedom.
INLIER_M2 = 11.34


@dataclass(frozen=True)
class NdtResult:
    """Outcome of one registration.

    transform: 4x4 scan-to-map pose. score: NDT score (sum over points, higher is better).
    fitness: fraction of the (downsampled) scan points within Mahalanobis distance sqrt(11.34) of a
    neighbour cell. rmse: RMS point-to-plane distance (m) of those points along their cell's
    normal. covariance: inverse of the negated score Hessian over (x, y, z, roll, pitch, yaw)
    increments when requested (a relative, not a calibrated, uncertainty)."""

    transform: np.ndarray
    score: float
    fitness: float
    rmse: float
    iterations: int
    converged: bool
    n_points: int
    covariance: np.ndarray | None = None

    @property
    def mean_score(self) -> float:
        return self.score / self.n_points if self.n_points else 0.0


@dataclass(frozen=True)
class _Eval:
    score: float
    gradient: np.ndarray
    hessian: np.ndarray
    inliers: float  # scan points within sqrt(INLIER_M2) Mahalanobis distance of a neighbour cell
    plane_sq: float  # sum of their squared point-to-plane distances


def preprocess_scan(scan_xyz: np.ndarray, config: NdtConfig) -> np.ndarray:
    """Range-filtered and (when scan_voxel > 0) voxel-downsampled scan, float64 (n, 3)."""
    pts = _xyz(scan_xyz)
    min_r2, max_r2 = _range2(config)
    if config.scan_voxel > 0:
        return _kernels.voxel_downsample(pts, float(config.scan_voxel), min_r2, max_r2)
    return _kernels.filter_range(np.ascontiguousarray(pts, dtype=np.float64), min_r2, max_r2)


@dataclass(frozen=True)
class ScanVoxels:
    """A scan's voxel filter with each cell's mean point time kept, so that the cells' centroids can be moved by
    a velocity (a deskew's translation, velocity * time, is linear in time) without filtering the scan again."""

    sums: np.ndarray  # (M, 5): sums of x, y, z, time; count

    @classmethod
    def of(cls, scan_xyz: np.ndarray, times: np.ndarray, config: NdtConfig) -> ScanVoxels:
        """Cells of side config.scan_voxel (> 0) of the range-filtered scan, times (N,) s after the stamp."""
        pts = _xyz(scan_xyz)
        times = np.ascontiguousarray(times, dtype=np.float64).ravel()
        if len(times) != len(pts):
            raise ValueError(f"{len(times)} point times for {len(pts)} points")
        min_r2, max_r2 = _range2(config)
        return cls(_kernels.voxel_sums(pts, times, float(config.scan_voxel), min_r2, max_r2))

    def centroids(self, velocity: np.ndarray) -> np.ndarray:
        """Each cell's centroid after its points moved by velocity (3,) * their time: the filtered scan."""
        return _kernels.moved_centroids(self.sums, np.ascontiguousarray(velocity[:3], dtype=np.float64))


def _xyz(scan_xyz: np.ndarray) -> np.ndarray:
    pts = np.asarray(scan_xyz)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"expected scan points of shape (N, 3), got {pts.shape}")
    return pts[:, :3]


def _range2(config: NdtConfig) -> tuple[float, float]:
    return config.min_range**2, (config.max_range**2 if np.isfinite(config.max_range) else np.inf)


class _Problem:
    """The NDT score of a fixed scan against a fixed map as a function of the six increments
    (map-frame translation, sensor-frame Euler angles) applied to a base pose."""

    def __init__(self, ndt_map: NdtMap, points: np.ndarray, base: np.ndarray, config: NdtConfig) -> None:
        self.map = ndt_map
        self.points = points
        self.base_rot = np.ascontiguousarray(base[:3, :3], dtype=np.float64)
        self.base_trans = np.ascontiguousarray(base[:3, 3], dtype=np.float64)
        self.d1, self.d2 = config.gaussian_constants()
        self.near = ndt_map.neighbourhood(config.neighbor_search)

    def matrix(self, p: np.ndarray) -> np.ndarray:
        rot, _, _ = _kernels.pose_derivatives(self.base_rot, np.ascontiguousarray(p[3:], dtype=np.float64))
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = rot, self.base_trans + p[:3]
        return m

    def evaluate(self, p: np.ndarray, hessian: bool = True) -> _Eval:
        m, near = self.map, self.near
        with _kernels.threads_for(len(self.points)):
            out = self._terms(m, near, p, hessian)
        row = _kernels.ROW
        return _Eval(float(out[0]), out[1:7], out[7:row].reshape(6, 6), float(out[row]), float(out[row + 1]))

    def _terms(self, m: NdtMap, near: Neighbourhood, p: np.ndarray, hessian: bool) -> np.ndarray:
        return _kernels.score_terms(
            self.points, self.base_rot, self.base_trans, np.ascontiguousarray(p, dtype=np.float64), near.keys,
            near.values, near.starts, near.members, m.packed(), 1.0 / m.resolution, near.radius2, self.d1, self.d2,
            INLIER_M2, hessian,
        )  # fmt: skip

    def fitness(self, at: _Eval) -> tuple[float, float]:
        """Share of the points that are inliers, and their RMS point-to-plane distance, at an evaluation."""
        n = len(self.points)
        rmse = float(np.sqrt(at.plane_sq / at.inliers)) if at.inliers else float("inf")
        return (at.inliers / n if n else 0.0), rmse


def newton_direction(gradient: np.ndarray, hessian: np.ndarray) -> np.ndarray:
    """Ascent direction solving (-H) d = g, with the eigenvalues of -H replaced by their magnitudes
    (floored) so that a saddle or a badly conditioned Hessian never points the step downhill."""
    return _kernels.newton_direction(np.ascontiguousarray(gradient, dtype=np.float64),
                                     np.ascontiguousarray(hessian, dtype=np.float64))


def register(
    ndt_map: NdtMap,
    scan_xyz: np.ndarray,
    initial: np.ndarray | None = None,
    config: NdtConfig | None = None,
    preprocessed: bool = False,
) -> NdtResult:
    """Align a scan (N, 3) in its sensor frame to the map, starting from `initial` (4x4).

    `preprocessed=True` skips the range and voxel filter (the points are used as given)."""
    config = config or NdtConfig()
    if abs(ndt_map.resolution - config.resolution) > 1e-9:
        raise ValueError(f"map built at {ndt_map.resolution} m but config.resolution is {config.resolution} m")
    base = np.eye(4) if initial is None else np.asarray(initial, dtype=np.float64)
    if base.shape != (4, 4) or not np.isfinite(base).all():
        raise ValueError("initial must be a finite 4x4 matrix")
    points = np.ascontiguousarray(scan_xyz[:, :3], dtype=np.float64) if preprocessed else preprocess_scan(
        scan_xyz, config
    )
    if len(points) == 0:
        return NdtResult(base.copy(), 0.0, 0.0, float("inf"), 0, False, 0)
    problem = _Problem(ndt_map, points, base, config)
    p, current, iterations, converged = _newton(problem, config)
    fitness, rmse = problem.fitness(current)
    covariance = None
    if config.compute_covariance:
        covariance = np.linalg.pinv(-current.hessian)
    return NdtResult(problem.matrix(p), current.score, fitness, rmse, iterations, converged, len(points), covariance)


def _newton(problem: _Problem, config: NdtConfig) -> tuple[np.ndarray, _Eval, int, bool]:
    p = np.zeros(6)
    current = problem.evaluate(p)
    for iteration in range(1, config.max_iterations + 1):
        delta = newton_direction(current.gradient, current.hessian)
        norm = float(np.linalg.norm(delta))
        if not np.isfinite(norm):
            return p, current, iteration - 1, False
        if _small(delta, config):
            # the full Newton increment is already below tolerance: stepping it would only probe
            # the score's cell-boundary discontinuities
            return p, current, iteration - 1, True
        if _small(delta, config, factor=10.0):
            # near the optimum the quadratic model is good and a line search would only probe the
            # score's cell-boundary discontinuities (at 1e-5 m they cost it all its evaluations)
            p = p + delta
            current = problem.evaluate(p)
            continue
        if norm < ENDGAME * config.step_size:
            # near the optimum the score's cell-boundary discontinuities break the Wolfe conditions a More-Thuente
            # search insists on (it then took 10 evaluations for a step of ~1e-5, and 10 more up the gradient):
            # take the Newton step, or half of it, where it raises the score, else stop here
            step, trial = _backtrack(problem, p, current, delta)
            if trial is None:
                return p, current, iteration, True
            p, current = p + step, trial
            if _small(step, config):
                return p, current, iteration, True
            continue
        direction = delta / norm
        found = _line_search(problem, p, current, direction, min(norm, config.step_size), config)
        if found.payload is None:
            # the Newton direction gives no decrease: try steepest ascent before calling it a maximum
            direction = current.gradient / max(float(np.linalg.norm(current.gradient)), 1e-300)
            found = _line_search(problem, p, current, direction, config.step_size, config)
        if found.payload is None:  # no step improves the score: a (local) maximum
            return p, current, iteration, True
        step = found.step * direction
        p = p + step
        current = found.payload
        if _small(step, config):
            return p, current, iteration, True
    return p, current, config.max_iterations, False


def _backtrack(problem: _Problem, p: np.ndarray, current: _Eval, delta: np.ndarray,
               halvings: int = 2) -> tuple[np.ndarray, _Eval | None]:  # fmt: skip
    """The first of delta, delta / 2, ... (`halvings` times) that raises the score, with its evaluation."""
    step = delta
    for _ in range(halvings + 1):
        trial = problem.evaluate(p + step)
        if trial.score > current.score:
            return step, trial
        step = 0.5 * step
    return step, None


def _line_search(
    problem: _Problem, p: np.ndarray, current: _Eval, direction: np.ndarray, first: float, config: NdtConfig
) -> LineSearchResult:
    """More-Thuente along `direction` from p on the negated score (the line search minimises)."""

    def phi(step: float) -> tuple[float, float, _Eval]:
        ev = problem.evaluate(p + step * direction)
        return -ev.score, -float(ev.gradient @ direction), ev

    return more_thuente(phi, -current.score, -float(current.gradient @ direction), first, config.step_size,
                        max_evals=config.line_search_max_evals)


def _small(increment: np.ndarray, config: NdtConfig, factor: float = 1.0) -> bool:
    t0, t1, t2, r0, r1, r2 = (float(v) for v in increment)
    return (math.sqrt(t0 * t0 + t1 * t1 + t2 * t2) < factor * config.translation_tolerance
            and math.sqrt(r0 * r0 + r1 * r1 + r2 * r2) < factor * config.rotation_tolerance)
