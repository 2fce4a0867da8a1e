"""Localising a sequence of scans against an NDT map: a constant-velocity prediction per scan,
a per-scan fitness, and poor matches flagged (and optionally re-tried) — never a silent jump."""

from __future__ import annotations

import csv
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from lidarbench.pipeline.errors import LocalizationError
from lidarbench.pipeline.ndt import _kernels
from lidarbench.pipeline.ndt.config import NdtConfig, NeighborSearch
from lidarbench.pipeline.ndt.gyro import GyroRotations
from lidarbench.pipeline.ndt.registration import NdtResult, ScanVoxels, preprocess_scan, register
from lidarbench.pipeline.ndt.voxel_map import NdtMap
from lidarbench.pipeline.progress import Progress
from lidarbench.pipeline.trajectory.core import Trajectory
from scipy.spatial.transform import Rotation

# (stamp, xyz) or (stamp, xyz, per-point times in s after the stamp, for deskewing)
Scan = tuple[float, np.ndarray] | tuple[float, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class PoorMatch:
    index: int
    stamp: float
    reason: str


@dataclass
class LocalizationResult:
    """Per scan: stamp, pose (4x4, sensor to map), NDT fitness/rmse/score/iterations, whether the
    match converged, was flagged poor, or needed a retry, and the compute time; `warnings` lists
    every poor match with its stamp and reason."""

    stamps: np.ndarray
    poses: np.ndarray
    fitness: np.ndarray
    rmse: np.ndarray
    scores: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    poor: np.ndarray
    retried: np.ndarray
    seconds: np.ndarray
    warnings: list[PoorMatch] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.stamps)

    def trajectory(self) -> Trajectory:
        quats = Rotation.from_matrix(self.poses[:, :3, :3]).as_quat() if len(self) else np.zeros((0, 4))
        return Trajectory(self.stamps.copy(), self.poses[:, :3, 3].copy(), quats, meta={"source": "ndt"})

    def write_fitness_csv(self, path: str | Path) -> None:
        with open(path, "w", newline="") as fh:
            out = csv.writer(fh)
            out.writerow(["stamp", "fitness", "rmse", "score", "iterations", "converged", "poor", "retried",
                          "seconds"])
            for i in range(len(self)):
                out.writerow([f"{self.stamps[i]:.9f}", f"{self.fitness[i]:.6f}", f"{self.rmse[i]:.6f}",
                              f"{self.scores[i]:.4f}", int(self.iterations[i]), int(self.converged[i]),
                              int(self.poor[i]), int(self.retried[i]), f"{self.seconds[i]:.6f}"])


@dataclass
class _Rows:
    """Accumulates per-scan outcomes before they become a LocalizationResult."""

    stamps: list[float] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    results: list[NdtResult] = field(default_factory=list)
    poor: list[bool] = field(default_factory=list)
    retried: list[bool] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    warnings: list[PoorMatch] = field(default_factory=list)

    def add(self, stamp: float, pose: np.ndarray, res: NdtResult, poor: bool, retried: bool, secs: float) -> None:
        self.stamps.append(float(stamp))
        self.poses.append(pose)
        self.results.append(res)
        self.poor.append(poor)
        self.retried.append(retried)
        self.seconds.append(secs)

    def finish(self) -> LocalizationResult:
        r = self.results
        return LocalizationResult(
            stamps=np.asarray(self.stamps, dtype=np.float64),
            poses=np.asarray(self.poses).reshape(-1, 4, 4),
            fitness=np.array([x.fitness for x in r]),
            rmse=np.array([x.rmse for x in r]),
            scores=np.array([x.score for x in r]),
            iterations=np.array([x.iterations for x in r], dtype=np.int64),
            converged=np.array([x.converged for x in r], dtype=bool),
            poor=np.asarray(self.poor, dtype=bool),
            retried=np.asarray(self.retried, dtype=bool),
            seconds=np.asarray(self.seconds),
            warnings=self.warnings,
        )


@dataclass
class _MotionModel:
    """Constant velocity in the body frame, from the last two accepted poses."""

    pose: np.ndarray
    stamp: float
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))  # (v, omega) per second

    def predict(self, stamp: float, gyro: GyroRotations | None = None) -> np.ndarray:
        """The pose at `stamp`: the rotation since the last accepted pose from `gyro` where it covers the
        interval (a pushed cart's sway changes its rate from scan to scan), else from the constant rate."""
        dt = stamp - self.stamp
        step = np.eye(4)
        rotvec = self.twist[3:] * dt
        if gyro is not None and dt > 0 and gyro.covers(self.stamp, stamp):
            rotvec = gyro.rotvecs(self.stamp, np.array([dt]))[0]
        step[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
        step[:3, 3] = self.twist[:3] * dt
        return self.pose @ step

    def twist_to(self, pose: np.ndarray, stamp: float) -> np.ndarray:
        """The body twist that carries the last accepted pose to `pose` at `stamp`."""
        dt = stamp - self.stamp
        if dt <= 0:
            return self.twist
        rel = np.linalg.inv(self.pose) @ pose
        return np.concatenate([rel[:3, 3], Rotation.from_matrix(rel[:3, :3]).as_rotvec()]) / dt

    def accept(self, pose: np.ndarray, stamp: float) -> None:
        self.twist = self.twist_to(pose, stamp)
        self.pose, self.stamp = pose, stamp


def pose_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (rad) between two poses."""
    rel = np.linalg.inv(a) @ b
    cos = np.clip((np.trace(rel[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(np.arccos(cos))


def judge(res: NdtResult, prediction: np.ndarray | None, config: NdtConfig) -> str:
    """Why a match is poor ('' when it is fine)."""
    reasons = []
    if res.fitness < config.min_fitness:
        reasons.append(f"fitness {res.fitness:.2f} < {config.min_fitness:.2f}")
    if not res.converged:
        reasons.append(f"no convergence in {res.iterations} iterations")
    if prediction is not None:
        dt, dr = pose_difference(prediction, res.transform)
        if dt > config.max_translation_jump or dr > config.max_rotation_jump:
            reasons.append(f"jump of {dt:.2f} m / {np.degrees(dr):.1f} deg from the motion-model prediction")
    return "; ".join(reasons)


def _match(
    ndt_map: NdtMap, points: np.ndarray, guess: np.ndarray, fallback: np.ndarray | None,
    prediction: np.ndarray | None, config: NdtConfig,
) -> tuple[NdtResult, str, bool]:
    """Register from `guess`; when poor and retries are on, try a wider basin (26 neighbour
    cells, twice the iterations) from the guess and a plain match from `fallback`, keep the
    best-fitting acceptable one."""
    res = register(ndt_map, points, guess, config, preprocessed=True)
    reason = judge(res, prediction, config)
    if not reason or not config.retry_poor:
        return res, reason, False
    wide = replace(config, neighbor_search=NeighborSearch.DIRECT26, max_iterations=2 * config.max_iterations)
    starts = [(guess, wide)] + ([(fallback, config)] if fallback is not None else [])
    candidates = [(res, reason)]
    for start, cfg in starts:
        alt = register(ndt_map, points, start, cfg, preprocessed=True)
        if cfg is wide:  # polish with the configured neighbourhood so all outputs are comparable
            alt = register(ndt_map, points, alt.transform, config, preprocessed=True)
        candidates.append((alt, judge(alt, prediction, config)))
    good = [c for c in candidates if not c[1]]
    pool = good or candidates
    best = max(pool, key=lambda c: c[0].fitness)
    return best[0], best[1], True


def _first_match(
    ndt_map: NdtMap, points: np.ndarray, guess: np.ndarray, fallback: np.ndarray | None,
    prediction: np.ndarray | None, config: NdtConfig,
) -> tuple[NdtResult, str, bool]:
    """_match on every coarse_stride-th point (the caller polishes with all of them); a poor coarse match gets
    the whole scan's chance before it is called poor."""
    res, reason, retried = _match(ndt_map, points[:: config.coarse_stride], guess, fallback, prediction, config)
    if reason and config.coarse_stride > 1:
        res, reason, retried = _match(ndt_map, points, guess, fallback, prediction, config)
    return res, reason, retried


def localize_sequence(
    ndt_map: NdtMap,
    scans: Iterable[Scan],
    initial: np.ndarray,
    config: NdtConfig | None = None,
    progress: Progress | None = None,
    total: int | None = None,
    gyro: GyroRotations | None = None,
) -> LocalizationResult:
    """Localise scans (stamp, xyz in the sensor frame[, per-point times]) in order, the first from
    `initial` (4x4), each next one from the constant-velocity prediction; with per-point times and
    config.deskew, each scan is first deskewed to its stamp with the motion model's velocity.
    A poor match (fitness below config.min_fitness, no convergence, or further from the prediction than max_*_jump) is
    re-tried when config.retry_poor, then flagged in `poor`/`warnings`; it reports the prediction
    (config.poor_pose == "prediction") or the match, and never updates the motion model.
    `total` (the number of scans, when `scans` has no len) scales the progress. With `gyro` (the lidar's rotation
    from a gyro, stamps on the scans' clock), each point's rotation comes from it and only the velocity from the
    poses."""
    config = config or NdtConfig()
    total = total if total is not None else (len(scans) if isinstance(scans, Sequence) else None)
    model: _MotionModel | None = None
    rows = _Rows()
    for index, item in enumerate(scans):
        _report(progress, index, total, rows)
        start = time.perf_counter()
        stamp, xyz, times = _unpack(item)
        twist = model.twist if model is not None else np.zeros(6)
        moving = config.deskew and times is not None and (gyro is not None or bool(twist.any()))
        sweep = _Sweep(xyz, times, stamp, gyro) if moving else None
        points = sweep.filtered(twist, config) if sweep is not None else preprocess_scan(xyz, config)
        prediction = model.predict(stamp, gyro) if model else np.asarray(initial, dtype=np.float64)
        fallback = model.pose if model is not None and model.twist.any() else None
        res, reason, retried = _first_match(ndt_map, points, prediction, fallback, prediction if model else None,
                                            config)
        deskews = config.deskew_passes - 1 if moving and model is not None else 0
        for k in range(0 if reason else max(deskews, int(config.coarse_stride > 1))):
            if k < deskews:  # the motion over this sweep is better told by this match than by the previous two
                twist = model.twist_to(res.transform, stamp)  # type: ignore[union-attr]
                points = sweep.filtered(twist, config)  # type: ignore[union-attr]
            again = register(ndt_map, points, res.transform, config, preprocessed=True)
            if not judge(again, prediction, config):
                res = again
        if reason:
            rows.warnings.append(PoorMatch(index, float(stamp), reason))
            pose = prediction if config.poor_pose == "prediction" else res.transform
        else:
            pose = res.transform
            if model is None:
                model = _MotionModel(pose, float(stamp))
            else:
                model.accept(pose, float(stamp))
        rows.add(stamp, pose, res, bool(reason), retried, time.perf_counter() - start)
    _report(progress, len(rows.stamps), total, rows, done=True)
    return rows.finish()


def localize_each(
    ndt_map: NdtMap,
    scans: Iterable[Scan],
    initials: Sequence[np.ndarray],
    config: NdtConfig | None = None,
    progress: Progress | None = None,
) -> LocalizationResult:
    """Register every scan independently from its own initial guess (no motion model); a match
    is poor on low fitness, no convergence, or a correction beyond max_*_jump from its guess."""
    config = config or NdtConfig()
    rows = _Rows()
    total = len(initials)
    for index, item in enumerate(scans):
        stamp, xyz, _ = _unpack(item)
        if index >= total:
            raise LocalizationError(f"more scans than initial guesses ({total})")
        _report(progress, index, total, rows)
        start = time.perf_counter()
        guess = np.asarray(initials[index], dtype=np.float64)
        points = preprocess_scan(xyz, config)
        res, reason, retried = _first_match(ndt_map, points, guess, None, guess, config)
        if not reason and config.coarse_stride > 1:
            again = register(ndt_map, points, res.transform, config, preprocessed=True)
            if not judge(again, guess, config):
                res = again
        if reason:
            rows.warnings.append(PoorMatch(index, float(stamp), reason))
        pose = guess if reason and config.poor_pose == "prediction" else res.transform
        rows.add(stamp, pose, res, bool(reason), retried, time.perf_counter() - start)
    _report(progress, len(rows.stamps), total, rows, done=True)
    return rows.finish()


def deskew_points(xyz: np.ndarray, times: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Points (N, >=3) measured at `times` (s after the stamp) in the sensor frame at the stamp, for the constant
    body twist (vx, vy, vz, wx, wy, wz) per second (compiled: 5 ms of CPU for a 131k-point OS0 frame, scipy's
    Rotation 18 ms)."""
    pts = np.ascontiguousarray(np.asarray(xyz)[:, :3], dtype=np.float64)
    return _kernels.deskew(pts, np.ascontiguousarray(times, dtype=np.float64).ravel(), twist)


@dataclass
class _Sweep:
    """One scan's points with their times, deskewed to its stamp and filtered, possibly several times with
    different velocities. Where the gyro covers the sweep its rotations are the same for every pass: the scan
    is rotated and voxel-filtered once, keeping each cell's mean time, and a pass only moves the cells'
    centroids by its velocity (the cells are those of the rotated points; a sweep's translation is centimetres)."""

    xyz: np.ndarray
    times: np.ndarray
    stamp: float
    gyro: GyroRotations | None
    voxels: ScanVoxels | None = None

    def __post_init__(self) -> None:
        self.times = np.ascontiguousarray(self.times, dtype=np.float64).ravel()
        t = self.times
        if self.gyro is not None and not (len(t) and self.gyro.covers(self.stamp + float(t.min()),
                                                                      self.stamp + float(t.max()))):
            self.gyro = None

    def filtered(self, twist: np.ndarray, config: NdtConfig) -> np.ndarray:
        """The scan in the sensor frame at the stamp, preprocessed: rotation from the gyro where it covers the
        sweep, else from `twist`; translation from `twist`."""
        if self.gyro is None:
            return preprocess_scan(deskew_points(self.xyz, self.times, twist), config)
        if config.scan_voxel <= 0:  # no cells to move: every point is
            rotated = self.gyro.rotate(self.xyz, self.stamp, self.times)
            missed = (rotated == 0).all(axis=1)[:, None]
            return preprocess_scan(np.where(missed, 0.0, rotated + twist[None, :3] * self.times[:, None]), config)
        if self.voxels is None:
            self.voxels = ScanVoxels.of(self.gyro.rotate(self.xyz, self.stamp, self.times), self.times, config)
        return self.voxels.centroids(twist[:3])


def _unpack(item: Scan) -> tuple[float, np.ndarray, np.ndarray | None]:
    if len(item) == 3:
        return float(item[0]), item[1], item[2]  # type: ignore[misc]
    return float(item[0]), item[1], None


def _report(progress: Progress | None, index: int, total: int | None, rows: _Rows, done: bool = False) -> None:
    if progress is None:
        return
    fraction = 1.0 if done else (index / total if total else 0.0)
    message = f"scan {index}" + (f"/{total}" if total else "")
    if rows.warnings:
        message += f", {len(rows.warnings)} poor"
    progress.update("localize", fraction, message)
