"""What every view of one tab knows about the selected sequence (plain data)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.manifest import Manifest
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.web.viewer.data import SequenceFiles, ViewerSettings, read_extrinsics_json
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
    extrinsic_sets: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    # The server's hidden-ground-truth setting when the sequence was loaded: then ground_truth is
    # None, track is not derived from it, and no view shows anything computed from it.
    gt_hidden: bool = False

    def extrinsics(self, kind: str | None = None) -> dict[str, np.ndarray]:
        """Sensor key -> 4x4 sensor->base_link; default: the best available set."""
        if kind is None:
            kind = next(k for k in ("calibrated", "twin", "published") if k in self.extrinsic_sets)
        return self.extrinsic_sets[kind]


def _keyed(manifest: Manifest, by_name: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {}
    for name, m in by_name.items():
        try:
            out[manifest.sensor(name).key] = m
        except KeyError:
            continue
    return out


def extrinsic_sets(manifest: Manifest, files: SequenceFiles) -> tuple[dict[str, dict[str, np.ndarray]], list[str]]:
    """nominal and published from the manifest; calibrated (calibration.json) and twin (the twin's
    extrinsics file) from the sequence folder when present."""
    sets = {kind: {manifest.sensor(e.sensor).key: e.matrix() for e in manifest.extrinsics[kind]}
            for kind in ("nominal", "published")}
    errors = []
    for kind, path in (("calibrated", files.calibration), ("twin", files.extrinsics_json)):
        if path is None:
            continue
        try:
            sets[kind] = _keyed(manifest, read_extrinsics_json(Path(path)))
        except ValueError as exc:
            errors.append(str(exc))
    return sets, errors
