"""What every view of one tab knows about the selected sequence (plain data)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.calibration.extrinsics import (
    ExtrinsicsError,
    ExtrinsicSet,
    manifest_set,
    read_sequence_extrinsics,
)
from lidarbench.pipeline.manifest import Manifest
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.web.viewer.data import SequenceFiles, ViewerSettings
from lidarbench.web.viewer.links import Selection
from lidarbench.web.viewer.playback import PoseTrack
from lidarbench.web.viewer.source import SequenceSource

HIDDEN_LABEL = "ground truth hidden for this sequence (benchmark test set)"


@dataclass
class ViewContext:
    client: Any  # viser.ClientHandle
    settings: ViewerSettings
    manifest: Manifest
    files: SequenceFiles
    source: SequenceSource | None = None
    ground_truth: Trajectory | None = None
    track: PoseTrack | None = None
    selection: Selection = field(default_factory=Selection)
    extrinsic_sets: dict[str, ExtrinsicSet] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    # The server's hidden-ground-truth setting when the sequence was loaded: then ground_truth is
    # None, track is not derived from it, and no view shows anything computed from it.
    gt_hidden: bool = False
    # The pose stream the platform follows when there is no ground truth (a generic bag's odometry).
    platform_topic: str | None = None

    def extrinsics(self, kind: str | None = None) -> ExtrinsicSet:
        """Sensor key -> 4x4 sensor->base_link; default: the best available set (a calibrated or twin set is
        completed from the published one, see ExtrinsicSet.filled)."""
        if kind is None:
            kind = next(k for k in ("calibrated", "twin", "published") if k in self.extrinsic_sets)
        return self.extrinsic_sets[kind]


    def mount(self, key: str) -> np.ndarray:
        """4x4 of a cloud layer into the platform frame: a TIERS lidar's extrinsic, a generic cloud
        topic's fixed tf chain to the topics' common frame, else identity (its own frame)."""
        if self.source is not None and self.source.is_topic_layer(key):
            m = self.source.mount(key)
            return m if m is not None else np.eye(4)
        return self.extrinsics().get(key, np.eye(4))


def extrinsic_sets(manifest: Manifest, files: SequenceFiles) -> tuple[dict[str, ExtrinsicSet], list[str]]:
    """nominal and published from the manifest; calibrated (calibration.json) and twin (the twin run's
    extrinsics) from the sequence folder when present, each completed from the published set (a calibration
    has no entry of its reference OS0 before issue 17; a twin has only the lidars it simulated)."""
    sets = {kind: manifest_set(manifest, kind) for kind in ("nominal", "published")}
    errors = []
    for kind, path in (("calibrated", files.calibration), ("twin", files.extrinsics_json)):
        if path is None:
            continue
        try:
            sets[kind] = read_sequence_extrinsics(Path(path), manifest)
        except ExtrinsicsError as exc:
            errors.append(str(exc))
    return sets, errors
