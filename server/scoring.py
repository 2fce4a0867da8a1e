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
from lidarbench.pipeline.diagnostics import Finding, InputError, Severity
from lidarbench.pipeline.errors import LidarbenchError
from lidarbench.pipeline.manifest import GroundTruthFile, Manifest
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.pipeline.trajectory.validate import UNUSABLE_ORIENTATION
from lidarbench.server.catalog import Catalog

FRAMES = ("sensor", "base_link")
MAX_PLOT_POINTS = 1500


# ValueError stays a second base: server/submitting.py turns a ValueError of score_upload into a field error.
class NotScorable(LidarbenchError, ValueError):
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

    def apply_to(self, submission: Any) -> None:
        for name in ("format", "gt_file", "ape_mean", "ape_std", "ape_rmse", "coverage", "matched",
                     "diverged", "diverged_reason"):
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
    return ApeConfig(align="se3", extrinsic=extrinsic)


def score_upload(catalog: Catalog, sequence: str, upload: Upload) -> Score:
    """Read, evaluate and summarise. Raises InputError (bad file), NotScorable, EvaluationError."""
    from lidarbench.pipeline.evaluation import evaluate_ape

    estimate, fmt, read_warnings = read_upload(upload)
    gt_file, reference = load_ground_truth(catalog, sequence)
    result = evaluate_ape(reference, estimate, ape_config(catalog, sequence, upload))
    full = result.to_dict(arrays=True)
    stats = result.stats
    diverged = bool(result.diverged)
    warnings = read_warnings + [str(w) for w in result.warnings]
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
    )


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
