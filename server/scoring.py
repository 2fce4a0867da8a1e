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
from lidarbench.pipeline.diagnostics import InputError
from lidarbench.pipeline.manifest import GroundTruthFile, Manifest
from lidarbench.pipeline.trajectory.core import Trajectory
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

    def apply_to(self, submission: Any) -> None:
        for name in ("format", "gt_file", "ape_mean", "ape_std", "ape_rmse", "coverage", "matched",
                     "diverged", "diverged_reason"):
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
    warnings = [str(f) for f in parsed.findings]
    return parsed.trajectory, str(parsed.format), warnings


def score_upload(catalog: Catalog, sequence: str, upload: Upload) -> Score:
    """Read, evaluate and summarise. Raises InputError (bad file), NotScorable, EvaluationError, ExtrinsicsError
    (a sensor the twin did not simulate)."""
    estimate, fmt, read_warnings = read_upload(upload)
    bench = catalog.benchmark(sequence)
    scored = bench.score(catalog.manifest, bench.ground_truth.load(), estimate, upload.sensor, upload.frame)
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
        full=scored.result.to_dict(arrays=True),
        warnings=read_warnings + scored.warnings,
    )


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _json_default(value: object) -> object:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)
