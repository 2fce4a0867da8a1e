"""Shared helpers of the tests/test_eval_*.py files (no tests here): evo 1.38.1 as the reference
implementation, fed the very arrays our readers produced, and synthetic estimates made from real
ground truth."""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.core.trajectory import PosePath3D, PoseTrajectory3D
from lidarbench.pipeline.evaluation.se3 import matrices_to_quaternions, quaternions_to_matrices
from lidarbench.pipeline.trajectory.core import Trajectory

EVO_RELATION = {
    "trans": evo_metrics.PoseRelation.translation_part,
    "rot": evo_metrics.PoseRelation.rotation_angle_deg,
    "full": evo_metrics.PoseRelation.full_transformation,
}
TOL = 1e-9


def evo_path(traj: Trajectory, identity_orientation: bool = False) -> PosePath3D:
    """evo's trajectory from our arrays (quaternions reordered to w, x, y, z)."""
    q = traj.quaternions[:, [3, 0, 1, 2]].copy()
    if identity_orientation:
        q = np.tile([1.0, 0.0, 0.0, 0.0], (len(traj), 1))
    if not traj.has_stamps:
        return PosePath3D(traj.positions.copy(), q)
    return PoseTrajectory3D(traj.positions.copy(), q, traj.stamps.copy())


@dataclass
class EvoRun:
    stats: dict[str, float]
    matched: int
    error: np.ndarray


def evo_prepare(
    ref: Trajectory,
    est: Trajectory,
    align: str,
    max_diff: float = 0.01,
    offset: float = 0.0,
    n_to_align: int | None = None,
    interpolate: bool = False,
    identity_orientation: bool = False,
) -> tuple[PosePath3D, PosePath3D]:
    """evo's sync + alignment, the steps evo_ape / evo_rpe run."""
    tr = evo_path(ref, identity_orientation)
    te = evo_path(est, identity_orientation)
    if isinstance(tr, PoseTrajectory3D) and isinstance(te, PoseTrajectory3D):
        method = evo_sync.SyncMethod.interpolation if interpolate else evo_sync.SyncMethod.nearest_time
        tr, te = evo_sync.associate_trajectories(tr, te, sync_method=method, max_diff=max_diff, offset_2=offset)
    n = -1 if n_to_align is None else n_to_align
    if align in ("se3", "sim3"):
        te.align(tr, correct_scale=align == "sim3", n=n)
    elif align == "origin":
        te.align_origin(tr)
    return tr, te


def evo_ape(ref: Trajectory, est: Trajectory, align: str, relation: str = "trans", **kw: object) -> EvoRun:
    tr, te = evo_prepare(ref, est, align, **kw)  # type: ignore[arg-type]
    metric = evo_metrics.APE(EVO_RELATION[relation])
    metric.process_data((tr, te))
    return EvoRun(metric.get_all_statistics(), tr.num_poses, metric.error)


def evo_rpe(
    ref: Trajectory, est: Trajectory, align: str, relation: str, delta: float, unit: str, **kw: object
) -> EvoRun:
    tr, te = evo_prepare(ref, est, align, **kw)  # type: ignore[arg-type]
    evo_unit = evo_metrics.Unit.frames if unit == "frames" else evo_metrics.Unit.meters
    metric = evo_metrics.RPE(EVO_RELATION[relation], delta, evo_unit, all_pairs=False)
    metric.process_data((tr, te))
    return EvoRun(metric.get_all_statistics(), tr.num_poses, metric.error)


def assert_stats_equal(ours: dict[str, float], evo: dict[str, float], context: str) -> None:
    """Every statistic within 1e-9 (sse, a sum of squares over thousands of poses, relative to its size)."""
    assert set(evo) <= set(ours), context
    for key, value in evo.items():
        tol = TOL * max(1.0, abs(value)) if key == "sse" else TOL
        assert abs(ours[key] - value) <= tol, f"{context}: {key} ours {ours[key]!r} evo {value!r}"


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _with(traj: Trajectory, stamps: np.ndarray, positions: np.ndarray, rotations: np.ndarray | None) -> Trajectory:
    quats = traj.quaternions if rotations is None else matrices_to_quaternions(rotations)
    return Trajectory(stamps, positions, quats, traj.has_orientation, traj.has_stamps, {"source": "synthetic"})


def rigid(gt: Trajectory, rng: np.random.Generator) -> Trajectory:
    """The ground truth seen from another world frame: rotated and translated."""
    r = _rot_z(rng.uniform(-np.pi, np.pi)) @ _rot_x(0.05)
    t = rng.uniform(-20, 20, 3)
    rot = np.matmul(r, quaternions_to_matrices(gt.quaternions)) if gt.has_orientation else None
    return _with(gt, gt.stamps.copy(), gt.positions @ r.T + t, rot)


def drifted(gt: Trajectory, rng: np.random.Generator) -> Trajectory:
    """Yaw and scale drift growing along the path, plus an offset frame."""
    k = np.linspace(0.0, 1.0, len(gt))
    yaw = np.deg2rad(rng.uniform(2.0, 6.0)) * k
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.zeros((len(gt), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    scale = 1.0 + 0.03 * k
    p = np.einsum("nij,nj->ni", r, gt.positions - gt.positions[0]) * scale[:, None] + gt.positions[0]
    p = p @ _rot_z(0.4).T + [3.0, -1.0, 0.5]
    rot = None
    if gt.has_orientation:
        rot = np.matmul(_rot_z(0.4), np.matmul(r, quaternions_to_matrices(gt.quaternions)))
    return _with(gt, gt.stamps.copy(), p, rot)


def noisy(gt: Trajectory, rng: np.random.Generator) -> Trajectory:
    """2 cm position noise, ~0.5 deg rotation noise, 2 ms stamp jitter."""
    p = gt.positions + rng.normal(0.0, 0.02, gt.positions.shape)
    rot = None
    if gt.has_orientation:
        axis = rng.normal(size=(len(gt), 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        half = np.deg2rad(rng.normal(0.0, 0.5, len(gt))) / 2
        dq = np.concatenate([axis * np.sin(half)[:, None], np.cos(half)[:, None]], axis=1)
        rot = np.matmul(quaternions_to_matrices(gt.quaternions), quaternions_to_matrices(dq))
    stamps = gt.stamps + rng.normal(0.0, 0.002, len(gt)) if gt.has_stamps else gt.stamps.copy()
    stamps = np.maximum.accumulate(stamps)
    return _with(gt, stamps, p, rot)


def subsampled(gt: Trajectory, rng: np.random.Generator) -> Trajectory:
    """Every 5th pose of a noisy copy (an estimate at a fifth of the ground-truth rate)."""
    return noisy(gt, rng).subset(np.arange(0, len(gt), 5))


def time_shifted(gt: Trajectory, rng: np.random.Generator) -> Trajectory:
    """A rigidly moved copy whose clock runs 0.731 s ahead (score with offset=-0.731)."""
    out = rigid(gt, rng)
    return Trajectory(out.stamps + 0.731, out.positions, out.quaternions, out.has_orientation, out.has_stamps)


def partial(gt: Trajectory, rng: np.random.Generator) -> Trajectory:
    """A noisy copy that stops at 40 % of the run (low coverage)."""
    est = noisy(gt, rng)
    return est.subset(np.arange(int(0.4 * len(gt))))


VARIANTS: dict[str, tuple[Callable[[Trajectory, np.random.Generator], Trajectory], float]] = {
    # name: (maker, offset to pass to the association)
    "rigid": (rigid, 0.0),
    "drifted": (drifted, 0.0),
    "noisy": (noisy, 0.0),
    "subsampled": (subsampled, 0.0),
    "time_shifted": (time_shifted, -0.731),
    "partial": (partial, 0.0),
}


def copy_trajectory(traj: Trajectory) -> Trajectory:
    return copy.deepcopy(traj)
