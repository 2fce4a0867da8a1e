"""Scoring an uploaded trajectory: read it with the pipeline's readers, evaluate APE against the
sequence's ground truth with the sensor's extrinsic, and summarise it the way the leaderboard shows it.

Leaderboard convention (the paper's Table III): translation APE after SE(3) Umeyama alignment, mean and
std in metres; N/A when the diverged rule fires. Ground truth: the FIRST file the manifest lists for the
sequence (for Forest01/02 that is the TUM export of the MOCAP; the second file is the same data in the
TIERS CSV layout). A digital-twin sequence (server.twins) is scored against the twin's exact base_link
trajectory with the extrinsics the twin simulated."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from lidarbench.pipeline.diagnostics import InputError
from lidarbench.pipeline.manifest import GroundTruthFile, Manifest
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.server.catalog import Catalog

FRAMES = ("sensor", "base_link")
MAX_PLOT_POINTS = 1500


class NotScorable(ValueError):
    """The sequence cannot be scored (no ground truth); HTTP 409 with this message."""


@dataclass(frozen=True)
class Upload:
    data: bytes
    filename: str
    format: str | None  # None: detect from the content and name
    sensor: str  # a manifest sensor key, e.g. OS0
    frame: str  # "sensor": poses of the sensor's frame (the extrinsic is applied); "base_link": already


@dataclass(frozen=True)
class Score:
    """What a submission stores: the leaderboard figures and the full evaluation result."""

    format: str
    gt_file: str
    ape_mean: float | None
    ape_std: float | None
    ape_rmse: float | None
    coverage: float
    matched: int
    diverged: bool
    diverged_reason: str | None
    full: dict[str, Any]
    warnings: list[str]
    rpe_mean: float | None = None
    kitti_t_percent: float | None = None
    fingerprint: str | None = None
    copy_of_ground_truth: str | None = None  # why the upload reproduces the ground truth (guards), else None

    def apply_to(self, submission: Any) -> None:
        for name in ("format", "gt_file", "ape_mean", "ape_std", "ape_rmse", "coverage", "matched",
                     "diverged", "diverged_reason", "rpe_mean", "kitti_t_percent", "fingerprint"):
            setattr(submission, name, getattr(self, name))
        submission.score_json = json.dumps(self.full, default=_json_default)
        submission.warnings_json = json.dumps(self.warnings)
        submission.status = "scored"
        submission.error = None


def ground_truth_file(manifest: Manifest, sequence: str) -> GroundTruthFile:
    seq = manifest.sequence(sequence)
    if not seq.ground_truth.files:
        raise NotScorable(f"sequence {seq.name} has no ground truth in the dataset, so it cannot be scored; "
                          "pick a sequence with ground truth (see GET /api/sequences)")
    return seq.ground_truth.files[0]


def load_ground_truth(source: Manifest | Catalog, sequence: str) -> tuple[GroundTruthFile, Trajectory]:
    from lidarbench.pipeline.trajectory.read import parse_trajectory

    twin = source.twin(sequence) if isinstance(source, Catalog) else None
    if twin is not None:
        return twin.sequence.ground_truth.files[0], twin.load_ground_truth()
    manifest = source.manifest if isinstance(source, Catalog) else source
    gt = ground_truth_file(manifest, sequence)
    path = manifest.resolve(gt.path)
    return gt, parse_trajectory(path.read_bytes(), path.name, gt.format).trajectory


def read_upload(upload: Upload) -> tuple[Trajectory, str, list[str]]:
    """Parse the uploaded file (InputError with file:line findings when it is not usable)."""
    from lidarbench.pipeline.trajectory.read import parse_trajectory

    if not upload.data.strip():
        raise InputError.single("the file is empty", upload.filename)
    parsed = parse_trajectory(upload.data, upload.filename, upload.format or None)
    warnings = [str(f) for f in parsed.findings]
    return parsed.trajectory, str(parsed.format), warnings


def sensor_extrinsic(catalog: Catalog, sequence: str, sensor: str) -> np.ndarray:
    """sensor -> base_link: the twin's own for a digital twin (KeyError if it lacks that lidar), else the
    manifest's published one."""
    twin = catalog.twin(sequence)
    if twin is not None:
        return twin.extrinsic(catalog.manifest, sensor)
    return catalog.manifest.extrinsic(sensor).matrix()


def ape_config(catalog: Catalog, sequence: str, upload: Upload) -> Any:
    from lidarbench.pipeline.evaluation import ApeConfig

    extrinsic = sensor_extrinsic(catalog, sequence, upload.sensor) if upload.frame == "sensor" else None
    return ApeConfig(align="se3", extrinsic=extrinsic, kitti=True)


def score_upload(catalog: Catalog, sequence: str, upload: Upload) -> Score:
    """Read, evaluate and summarise. Raises InputError (bad file), NotScorable, EvaluationError."""
    from lidarbench.pipeline.benchmark.guards import fingerprint
    from lidarbench.pipeline.evaluation import evaluate_ape

    estimate, fmt, read_warnings = read_upload(upload)
    gt_file, reference = load_ground_truth(catalog, sequence)
    config = ape_config(catalog, sequence, upload)
    result = evaluate_ape(reference, estimate, config)
    full = result.to_dict(arrays=True)
    rpe = _rpe(reference, estimate, config)
    full["rpe"] = rpe.to_dict(arrays=True) if rpe is not None else None
    stats = result.stats
    diverged = bool(result.diverged)
    warnings = read_warnings + [str(w) for w in result.warnings]
    kitti = result.kitti.translation_percent if result.kitti is not None and not diverged else None
    return Score(
        format=fmt,
        gt_file=gt_file.path,
        ape_mean=None if diverged else _num(stats.get("mean")),
        ape_std=None if diverged else _num(stats.get("std")),
        ape_rmse=None if diverged else _num(stats.get("rmse")),
        coverage=float(result.coverage),
        matched=int(result.matched),
        diverged=diverged,
        diverged_reason=result.diverged_reason,
        full=full,
        warnings=warnings,
        rpe_mean=None if diverged or rpe is None else _num(rpe.stats.get("mean")),
        kitti_t_percent=_num(kitti),
        fingerprint=fingerprint(estimate.stamps, estimate.positions, estimate.quaternions),
        copy_of_ground_truth=_copy_reason(catalog, sequence, reference, estimate, result, config),
    )


def _rpe(reference: Trajectory, estimate: Trajectory, config: Any) -> Any:
    """RPE over pairs 1 m of path apart (as `lidarbench rpe --delta 1 --delta-unit m`); None when the path
    is too short for one pair."""
    from lidarbench.pipeline.evaluation import RpeConfig, evaluate_rpe
    from lidarbench.pipeline.evaluation.errors import EvaluationError

    rpe = RpeConfig(align=config.align, max_diff=config.max_diff, extrinsic=config.extrinsic,
                    diverged_rule=config.diverged_rule, delta=1.0, delta_unit="m")
    try:
        return evaluate_rpe(reference, estimate, rpe)
    except EvaluationError:
        return None


def _copy_reason(catalog: Catalog, sequence: str, reference: Trajectory, estimate: Trajectory, result: Any,
                 config: Any) -> str | None:
    """guards.copy_of_ground_truth on the score as submitted and, for a sensor-frame upload, as base_link (a
    downloaded ground truth is in base_link). Digital twins are exempt: their truth is exact, so a good
    estimate may legitimately approach zero error."""
    from dataclasses import replace

    from lidarbench.pipeline.benchmark.guards import copy_of_ground_truth
    from lidarbench.pipeline.evaluation import evaluate_ape
    from lidarbench.pipeline.evaluation.errors import EvaluationError

    if catalog.twin(sequence) is not None:
        return None
    rmses = [result.rmse_trans]
    if config.extrinsic is not None:
        try:
            rmses.append(evaluate_ape(reference, estimate, replace(config, extrinsic=None, kitti=False)).rmse_trans)
        except EvaluationError:
            pass
    kind = catalog.sequence(sequence).ground_truth.kind
    verdict = copy_of_ground_truth(rmses, estimate.stamps, reference.stamps, kind)
    return verdict.reason if verdict else None


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _num(value: object) -> float | None:
    try:
        out = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return out if np.isfinite(out) else None


def _json_default(value: object) -> object:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)
