"""The evaluation entry points the CLI, server and viewer call: plain dataclasses in and out.

Pipeline of both metrics (evo 1.38.1's order):
1. the sensor-to-base_link extrinsic, when given, turns the estimate into a base_link trajectory;
2. association (nearest stamp within max_diff, optionally interpolated; by index without stamps);
3. alignment fitted on the first ``n_to_align`` pairs and applied to the whole estimate;
4. the errors and their statistics.

The default alignment is SE(3) (the paper's convention); evo's default is none. Every result says
which alignment it used (``align`` and ``align_title`` in the JSON, the table's header).

Extrinsic convention: ``extrinsic`` E is the 4x4 transform from the sensor frame to base_link,
p_base = E @ p_sensor (the manifest's Extrinsic.matrix()). The estimate gives sensor poses
T_world_sensor, the reference describes base_link, so each estimated pose becomes
T_world_base = T_world_sensor @ inv(E). Only the right side changes: the estimate's world frame is
left as it is, which SE(3)/Sim(3)/origin alignment absorb; with alignment "none" the estimate's
world frame must already be the reference's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from lidarbench.pipeline.evaluation.alignment import Alignment, AlignMethod, fit_alignment
from lidarbench.pipeline.evaluation.diverged import DivergedRule
from lidarbench.pipeline.evaluation.errors import EvaluationError
from lidarbench.pipeline.evaluation.frames import rotation_offset_warning
from lidarbench.pipeline.evaluation.kitti import KittiResult, kitti_segment_errors
from lidarbench.pipeline.evaluation.metrics import (
    DeltaUnit,
    PoseRelation,
    ape_errors,
    rpe_errors,
    rpe_pairs,
    statistics,
)
from lidarbench.pipeline.evaluation.points import PointsScore, points_score
from lidarbench.pipeline.evaluation.se3 import matrices_to_quaternions, quaternions_to_matrices, rotate
from lidarbench.pipeline.evaluation.sync import DEFAULT_MAX_DIFF, Association, associate
from lidarbench.pipeline.trajectory.core import Trajectory


@dataclass(frozen=True)
class ApeConfig:
    """How `evaluate_ape` associates, aligns and scores (the CLI's flags override these defaults)."""

    align: AlignMethod = AlignMethod.SE3
    pose_relation: PoseRelation = PoseRelation.TRANS
    max_diff: float = DEFAULT_MAX_DIFF
    offset: float = 0.0
    n_to_align: int | None = None  # None or -1: all matched poses
    interpolate: bool = False
    extrinsic: np.ndarray | None = None  # 4x4 sensor -> base_link, applied to the estimate
    diverged_rule: DivergedRule = field(default_factory=DivergedRule)
    kitti: bool = False  # also compute the KITTI segment metric (needs orientations)

    def __post_init__(self) -> None:
        object.__setattr__(self, "align", AlignMethod(self.align))
        object.__setattr__(self, "pose_relation", PoseRelation(self.pose_relation))
        if self.max_diff < 0:
            raise EvaluationError(f"max_diff must be >= 0, got {self.max_diff}")
        if self.extrinsic is not None and np.shape(self.extrinsic) != (4, 4):
            raise EvaluationError(f"extrinsic must be a 4x4 matrix, got shape {np.shape(self.extrinsic)}")


@dataclass(frozen=True)
class RpeConfig(ApeConfig):
    """ApeConfig plus the pose pairs of `evaluate_rpe`: ``delta`` frames or metres apart."""

    delta: float = 1.0
    delta_unit: DeltaUnit = DeltaUnit.FRAMES
    all_pairs: bool = False  # evo_rpe --all_pairs: a pair from every pose instead of consecutive pairs

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "delta_unit", DeltaUnit(self.delta_unit))


@dataclass
class _Prepared:
    """Matched, aligned poses shared by APE and RPE."""

    association: Association
    alignment: Alignment
    ref_positions: np.ndarray
    est_positions: np.ndarray  # aligned
    ref_rotations: np.ndarray | None  # None for position-only data
    est_rotations: np.ndarray | None  # aligned
    coverage: float
    warnings: list[str]


@dataclass
class ApeResult:
    """What `evaluate_ape` found: the statistics, the per-pose errors and how they were obtained."""

    pose_relation: PoseRelation
    unit: str
    stats: dict[str, float]
    matched: int
    ref_poses: int
    est_poses: int
    coverage: float
    errors: np.ndarray  # per matched pose
    stamps: np.ndarray  # reference stamps of the pairs
    est_positions: np.ndarray  # aligned estimate, per pair
    ref_positions: np.ndarray
    alignment: Alignment
    association: str  # "nearest", "interpolated", "index"
    rmse_trans: float  # APE translation RMSE (m), whatever pose_relation is; used by the diverged rule
    points: PointsScore
    kitti: KittiResult | None
    diverged: bool
    diverged_reason: str | None
    warnings: list[str] = field(default_factory=list)

    def to_dict(self, arrays: bool = False) -> dict[str, object]:
        """JSON-ready summary (arrays as lists only when ``arrays``)."""
        out: dict[str, object] = {"metric": "ape", **_summary(self)}
        out["rmse_trans"] = self.rmse_trans
        out["points"] = self.points.to_dict()
        out["kitti"] = self.kitti.to_dict() if self.kitti else None
        if arrays:
            out["errors"] = self.errors.tolist()
            out["stamps"] = self.stamps.tolist()
            out["est_positions"] = self.est_positions.tolist()
            out["ref_positions"] = self.ref_positions.tolist()
        return out


@dataclass
class RpeResult:
    """What `evaluate_rpe` found: the statistics, the per-pair errors and how they were obtained."""

    pose_relation: PoseRelation
    unit: str
    delta: float
    delta_unit: DeltaUnit
    stats: dict[str, float]
    pairs: int
    matched: int
    ref_poses: int
    est_poses: int
    coverage: float
    errors: np.ndarray  # per pair
    pair_index: tuple[np.ndarray, np.ndarray]  # (i, j) into the matched poses
    stamps: np.ndarray  # reference stamp at the end of each pair
    est_positions: np.ndarray  # aligned estimate, per matched pose
    ref_positions: np.ndarray
    alignment: Alignment
    association: str
    diverged: bool
    diverged_reason: str | None
    warnings: list[str] = field(default_factory=list)
    all_pairs: bool = False

    def to_dict(self, arrays: bool = False) -> dict[str, object]:
        out: dict[str, object] = {"metric": "rpe", **_summary(self)}
        out.update(delta=self.delta, delta_unit=self.delta_unit.value, pairs=self.pairs, all_pairs=self.all_pairs)
        if arrays:
            out["errors"] = self.errors.tolist()
            out["stamps"] = self.stamps.tolist()
            out["pair_index"] = [self.pair_index[0].tolist(), self.pair_index[1].tolist()]
            out["est_positions"] = self.est_positions.tolist()
            out["ref_positions"] = self.ref_positions.tolist()
        return out


def _summary(r: ApeResult | RpeResult) -> dict[str, object]:
    return {
        "pose_relation": r.pose_relation.value,
        "unit": r.unit,
        **r.stats,
        "matched": r.matched,
        "ref_poses": r.ref_poses,
        "est_poses": r.est_poses,
        "coverage": r.coverage,
        "association": r.association,
        "align": r.alignment.method.value,
        "align_title": r.alignment.method.title,
        "align_evo_flags": r.alignment.method.evo_flags,
        "alignment_matrix": r.alignment.matrix.tolist(),
        "scale": r.alignment.scale,
        "aligned_poses": r.alignment.poses_used,
        "diverged": r.diverged,
        "diverged_reason": r.diverged_reason,
        "warnings": list(r.warnings),
    }


def evaluate_ape(ref: Trajectory, est: Trajectory, config: ApeConfig | None = None) -> ApeResult:
    """APE of ``est`` against ``ref``. Raises EvaluationError when it cannot be computed."""
    config = config or ApeConfig()
    p = _prepare(ref, est, config)
    errors = ape_errors(p.ref_positions, p.est_positions, config.pose_relation, p.ref_rotations, p.est_rotations)
    trans = (
        errors
        if config.pose_relation is PoseRelation.TRANS
        else ape_errors(p.ref_positions, p.est_positions, PoseRelation.TRANS)
    )
    rmse_trans = float(np.sqrt(np.mean(trans**2)))
    kitti = None
    if config.kitti:
        if p.ref_rotations is None or p.est_rotations is None:
            p.warnings.append("KITTI segment metric skipped: it needs orientations")
        else:
            kitti = kitti_segment_errors(p.ref_positions, p.ref_rotations, p.est_positions, p.est_rotations)
            if kitti is None:
                p.warnings.append("KITTI segment metric skipped: reference path shorter than 100 m")
    matched = len(p.association)
    diverged, reason = config.diverged_rule.judge(p.coverage, matched, rmse_trans)
    return ApeResult(
        config.pose_relation,
        config.pose_relation.unit,
        statistics(errors),
        matched,
        len(ref),
        len(est),
        p.coverage,
        errors,
        p.association.ref.stamps,
        p.est_positions,
        p.ref_positions,
        p.alignment,
        p.association.method,
        rmse_trans,
        points_score(trans),
        kitti,
        diverged,
        reason,
        p.warnings,
    )


def evaluate_rpe(ref: Trajectory, est: Trajectory, config: RpeConfig | None = None) -> RpeResult:
    """RPE of ``est`` against ``ref`` over consecutive pose pairs ``delta`` apart (chosen on the
    aligned estimate, as evo does with all_pairs=False)."""
    config = config or RpeConfig()
    p = _prepare(ref, est, config)
    pairs = rpe_pairs(p.est_positions, config.delta, config.delta_unit, config.all_pairs)
    errors = rpe_errors(p.ref_positions, p.est_positions, pairs, config.pose_relation, p.ref_rotations, p.est_rotations)
    if p.ref_rotations is None or p.est_rotations is None:
        p.warnings.append("position-only data: relative translations compared in the world frame")
    matched = len(p.association)
    rmse_trans = float(np.sqrt(np.mean(np.sum((p.est_positions - p.ref_positions) ** 2, axis=1))))
    diverged, reason = config.diverged_rule.judge(p.coverage, matched, rmse_trans)
    return RpeResult(
        config.pose_relation,
        config.pose_relation.unit,
        config.delta,
        config.delta_unit,
        statistics(errors),
        len(errors),
        matched,
        len(ref),
        len(est),
        p.coverage,
        errors,
        pairs,
        p.association.ref.stamps[pairs[1]],
        p.est_positions,
        p.ref_positions,
        p.alignment,
        p.association.method,
        diverged,
        reason,
        p.warnings,
        config.all_pairs,
    )


def apply_extrinsic(est: Trajectory, extrinsic: np.ndarray) -> Trajectory:
    """Sensor poses -> base_link poses: T_world_base = T_world_sensor @ inv(E), E: sensor -> base_link."""
    e = np.asarray(extrinsic, dtype=np.float64)
    inv_r = e[:3, :3].T
    inv_t = -inv_r @ e[:3, 3]
    if not est.has_orientation:
        if np.linalg.norm(inv_t) > 0.0:
            raise EvaluationError(
                "the estimate has no usable orientation, so the sensor-to-base_link lever arm of the "
                "extrinsic cannot be applied; evaluate without --extrinsic or supply orientations"
            )
        return est
    r = rotation_matrices(est)
    positions = rotate(r, np.broadcast_to(inv_t, est.positions.shape)) + est.positions
    rotated = np.matmul(r, inv_r)
    quats = matrices_to_quaternions(rotated)
    raw = rotated if est.rotations is not None else None
    return Trajectory(est.stamps, positions, quats, True, est.has_stamps, dict(est.meta), raw)


def rotation_matrices(traj: Trajectory) -> np.ndarray:
    """The matrices evaluation scores: a KITTI file's own, else those of the quaternions."""
    return traj.rotations if traj.rotations is not None else quaternions_to_matrices(traj.quaternions)


def _prepare(ref: Trajectory, est: Trajectory, config: ApeConfig) -> _Prepared:
    warnings: list[str] = []
    oriented = ref.has_orientation and est.has_orientation
    if config.pose_relation.needs_orientation and not oriented:
        who = "reference" if not ref.has_orientation else "estimate"
        raise EvaluationError(
            f"the {who} has no usable orientation (position-only), so the '{config.pose_relation.value}' "
            "pose relation cannot be computed; use --pose-relation trans"
        )
    if not oriented:
        who = " and ".join(n for n, t in (("reference", ref), ("estimate", est)) if not t.has_orientation)
        warnings.append(f"{who} without usable orientation: position-only evaluation")
    if config.extrinsic is not None:
        est = apply_extrinsic(est, config.extrinsic)
    assoc = associate(ref, est, config.max_diff, config.offset, config.interpolate)
    matched = len(assoc)
    if assoc.method == "index" and len(ref) != len(est):
        warnings.append(
            f"paired by index: {len(ref)} reference and {len(est)} estimated poses, using the first {matched}"
        )
    shorter = min(len(ref), len(est))
    if matched < shorter:
        warnings.append(
            f"matched {matched} of {shorter} poses of the shorter trajectory "
            f"(max. time difference {config.max_diff} s, offset {config.offset} s)"
        )
    alignment = _fit(assoc, config, oriented, warnings)
    ref_rot = est_rot = None
    needs_rot = oriented and (config.pose_relation.needs_orientation or isinstance(config, RpeConfig) or config.kitti)
    if needs_rot:
        ref_rot = rotation_matrices(assoc.ref)
        est_rot = alignment.apply_rotations(rotation_matrices(assoc.est))
    if oriented:
        offset = rotation_offset_warning(assoc, alignment, ref_rot, est_rot, config.extrinsic is not None)
        if offset:
            warnings.append(offset)
    return _Prepared(
        assoc,
        alignment,
        assoc.ref.positions,
        alignment.apply_positions(assoc.est.positions),
        ref_rot,
        est_rot,
        _coverage(ref, assoc),
        warnings,
    )


def _fit(assoc: Association, config: ApeConfig, oriented: bool, warnings: list[str]) -> Alignment:
    n = config.n_to_align
    umeyama = (AlignMethod.SE3, AlignMethod.SIM3, AlignMethod.SCALE)
    if n is not None and n >= 0 and config.align in umeyama and n > len(assoc):
        warnings.append(f"--n-to-align {n} exceeds the {len(assoc)} matched poses; all are used")
    if config.align is AlignMethod.ORIGIN and not oriented:
        warnings.append("origin alignment of position-only data: first positions matched by translation only")
    first_r: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
    if oriented and config.align is AlignMethod.ORIGIN:
        first = np.arange(1)
        first_r = (rotation_matrices(assoc.ref.subset(first))[0], rotation_matrices(assoc.est.subset(first))[0])
    return fit_alignment(config.align, assoc.ref.positions, assoc.est.positions, *first_r, n_to_align=n)


def _coverage(ref: Trajectory, assoc: Association) -> float:
    """Matched time span over the reference's time span (index span without stamps)."""
    if len(assoc) == 0 or len(ref) == 0:
        return 0.0
    if assoc.method == "index":
        return float((len(assoc) - 1) / (len(ref) - 1)) if len(ref) > 1 else 1.0
    span = ref.duration
    matched = float(assoc.ref.stamps[-1] - assoc.ref.stamps[0])
    return min(1.0, matched / span) if span > 0 else 1.0
