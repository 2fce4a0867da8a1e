"""Scoring an uploaded trajectory: read it with the pipeline's readers, score it by the benchmark policy
(pipeline.benchmark.policy: which ground truth, extrinsic, alignment and diverged rule — the viewer's Compare
view uses the same), and summarise it the way the leaderboard shows it (the paper's Table III: translation
APE mean and std in metres; N/A when the diverged rule fires)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from lidarbench.pipeline.benchmark.policy import FRAMES, NotScorable, benchmark
from lidarbench.pipeline.diagnostics import Finding, InputError, Severity
from lidarbench.pipeline.manifest import GroundTruthFile, Manifest
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.pipeline.trajectory.validate import UNUSABLE_ORIENTATION
from lidarbench.server.catalog import Catalog

__all__ = ["FRAMES", "NotScorable", "Score", "Upload", "ground_truth_file", "load_ground_truth", "read_upload",
           "score_upload", "sha256"]
MAX_PLOT_POINTS = 1500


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
    """The manifest entry of the file a dataset sequence is scored against (NotScorable without one)."""
    label = benchmark(manifest, sequence, None).ground_truth.label
    return next(f for f in manifest.sequence(sequence).ground_truth.files if f.path == label)


def load_ground_truth(source: Manifest | Catalog, sequence: str) -> tuple[GroundTruthFile, Trajectory]:
    """The ground truth the sequence is scored against, with its manifest-shaped entry."""
    if isinstance(source, Catalog):
        twin = source.twin(sequence)
        bench = source.benchmark(sequence)
        if twin is not None:
            return twin.sequence.ground_truth.files[0], bench.ground_truth.load()
        return ground_truth_file(source.manifest, sequence), bench.ground_truth.load()
    return ground_truth_file(source, sequence), benchmark(source, sequence, None).ground_truth.load()


def read_upload(upload: Upload) -> tuple[Trajectory, str, list[str]]:
    """Parse the uploaded file (InputError with file:line findings when it is not usable)."""
    from lidarbench.pipeline.trajectory.read import parse_trajectory

    if not upload.data.strip():
        raise InputError.single("the file is empty", upload.filename)
    parsed = parse_trajectory(upload.data, upload.filename, upload.format or None)
    if not parsed.trajectory.has_orientation:  # a zero or non-unit quaternion: refused, not scored position-only
        raise InputError([_orientation_error(f) for f in parsed.findings if f.message.startswith(
            UNUSABLE_ORIENTATION)] or [Finding(Severity.ERROR, "the orientations are not valid rotations",
                                               upload.filename)])
    warnings = [str(f) for f in parsed.findings]
    return parsed.trajectory, str(parsed.format), warnings


def _orientation_error(finding: Finding) -> Finding:
    message = finding.message.split("; positions kept")[0]
    return Finding(Severity.ERROR, f"{message}: every pose needs a unit quaternion (or rotation matrix)",
                   finding.path, finding.line, finding.column)


def score_upload(catalog: Catalog, sequence: str, upload: Upload) -> Score:
    """Read, evaluate and summarise. Raises InputError (bad file), NotScorable, EvaluationError, ExtrinsicsError
    (a sensor the twin did not simulate)."""
    from lidarbench.pipeline.benchmark.guards import fingerprint

    estimate, fmt, read_warnings = read_upload(upload)
    bench = catalog.benchmark(sequence)
    reference = bench.ground_truth.load()
    scored = bench.score(catalog.manifest, reference, estimate, upload.sensor, upload.frame)
    config = bench.ape_config(catalog.manifest, upload.sensor, upload.frame)
    full = scored.result.to_dict(arrays=True)
    rpe = _rpe(reference, estimate, config)
    full["rpe"] = rpe.to_dict(arrays=True) if rpe is not None else None
    kitti = None if scored.diverged else _kitti(reference, estimate, config)
    full["kitti"] = kitti.to_dict() if kitti is not None else None
    return Score(
        format=fmt,
        gt_file=bench.ground_truth.label,
        ape_mean=scored.ape_mean,
        ape_std=scored.ape_std,
        ape_rmse=scored.ape_rmse,
        coverage=scored.coverage,
        matched=scored.matched,
        diverged=scored.diverged,
        diverged_reason=scored.diverged_reason,
        full=full,
        warnings=read_warnings + scored.warnings,
        rpe_mean=None if scored.diverged or rpe is None else _num(rpe.stats.get("mean")),
        kitti_t_percent=_num(kitti.translation_percent) if kitti is not None else None,
        fingerprint=fingerprint(estimate.stamps, estimate.positions, estimate.quaternions),
        copy_of_ground_truth=None if bench.twin else _copy_reason(reference, estimate, scored.result, config,
                                                                  bench.ground_truth.kind),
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


def _kitti(reference: Trajectory, estimate: Trajectory, config: Any) -> Any:
    """The KITTI segment metric (100-800 m segments) under the same policy; None on a shorter path."""
    from dataclasses import replace

    from lidarbench.pipeline.evaluation import evaluate_ape

    return evaluate_ape(reference, estimate, replace(config, kitti=True)).kitti


def _copy_reason(reference: Trajectory, estimate: Trajectory, result: Any, config: Any, gt_kind: str) -> str | None:
    """guards.copy_of_ground_truth on the score as submitted and, for a sensor-frame upload, as base_link (a
    downloaded ground truth is in base_link). Not for digital twins: their truth is exact, so a good estimate
    may legitimately approach zero error."""
    from dataclasses import replace

    from lidarbench.pipeline.benchmark.guards import copy_of_ground_truth
    from lidarbench.pipeline.evaluation import evaluate_ape
    from lidarbench.pipeline.evaluation.errors import EvaluationError

    rmses = [result.rmse_trans]
    if config.extrinsic is not None:
        try:
            rmses.append(evaluate_ape(reference, estimate, replace(config, extrinsic=None)).rmse_trans)
        except EvaluationError:
            pass
    verdict = copy_of_ground_truth(rmses, estimate.stamps, reference.stamps, gt_kind)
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
