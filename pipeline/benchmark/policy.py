"""The benchmark policy: how a trajectory of a sequence and sensor is scored. The server's leaderboard and the
viewer's Compare view both score through here, so they show the same number.

* Ground truth: for a sequence of the dataset manifest, the FIRST file the manifest lists (for Forest01/02
  the TUM export of the MOCAP; the second file is the same data in the TIERS CSV layout); for a digital-twin
  sequence (pipeline.sequence), the twin's exact base_link trajectory. Never a file found by its name.
* Extrinsic: an estimate in a sensor's frame ("sensor") gets that sensor's extrinsic before alignment — the
  manifest's published one for a dataset sequence, the one the twin really simulated for a twin sequence
  (which differs from the published one under `--extrinsics perturbed`); "base_link" estimates get none.
* Alignment: SE(3) Umeyama over all matched poses (the paper's Table III).
* Diverged: `DivergedRule` (coverage below 50 %, translation RMSE above 5 m, fewer than 2 matched poses);
  a diverged run is N/A: no mean, std or RMSE.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from lidarbench.pipeline.calibration.extrinsics import ExtrinsicsError, ExtrinsicSet, manifest_set
from lidarbench.pipeline.errors import SequenceError
from lidarbench.pipeline.evaluation.diverged import DivergedRule
from lidarbench.pipeline.manifest import Manifest
from lidarbench.pipeline.sequence import DataDir, TwinSequence

if TYPE_CHECKING:
    from lidarbench.pipeline.evaluation.api import ApeConfig, ApeResult
    from lidarbench.pipeline.trajectory.core import Trajectory

LEADERBOARD_ALIGN = "se3"
FRAMES = ("sensor", "base_link")
TWIN_GT_KIND = "twin truth"


class UnknownSequence(SequenceError, KeyError):
    """A name that is neither a manifest sequence nor a twin sequence (a KeyError too, for older callers)."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class NotScorable(SequenceError, ValueError):
    """The sequence cannot be scored (it has no ground truth); the server answers 409 with this message."""


@dataclass(frozen=True)
class GroundTruthRef:
    """The ground-truth file a sequence is scored against. `label` is how a score records it (the manifest's
    relative path, or sequences/<Name>/<file> for a twin)."""

    path: Path
    format: str
    label: str
    kind: str

    def load(self) -> Trajectory:
        from lidarbench.pipeline.trajectory.read import parse_trajectory

        return parse_trajectory(self.path.read_bytes(), self.path.name, self.format).trajectory


@dataclass(frozen=True)
class BenchmarkScore:
    """One scored trajectory as the leaderboard shows it: figures are None when the run diverged (N/A)."""

    result: ApeResult
    ape_mean: float | None
    ape_std: float | None
    ape_rmse: float | None
    coverage: float
    matched: int
    diverged: bool
    diverged_reason: str | None
    warnings: list[str]


@dataclass(frozen=True)
class Benchmark:
    """How one sequence is scored (see the module doc); `extrinsics` is the set sensor-frame estimates get."""

    sequence: str
    ground_truth: GroundTruthRef
    extrinsics: ExtrinsicSet
    twin: bool
    align: str = LEADERBOARD_ALIGN
    diverged_rule: DivergedRule = field(default_factory=DivergedRule)

    def extrinsic(self, manifest: Manifest, sensor: str | None, frame: str | None) -> np.ndarray | None:
        """sensor -> base_link applied to an estimate in `frame` ("sensor" or "base_link"; None: base_link)."""
        if frame is None or frame == "base_link":
            return None
        if frame != "sensor":
            raise ExtrinsicsError(f"frame must be one of {', '.join(FRAMES)}, not {frame!r}")
        if not sensor:
            raise ExtrinsicsError("an estimate in a sensor's frame needs the sensor it was computed from")
        key = manifest.sensor(sensor).key
        if key not in self.extrinsics:
            if self.twin:
                raise ExtrinsicsError(f"the digital twin {self.sequence} has no {key} "
                                      f"(it simulated {', '.join(self.extrinsics)})")
            return self.extrinsics.matrix(manifest, key)  # raises, naming the set
        return self.extrinsics[key]

    def ape_config(self, manifest: Manifest, sensor: str | None, frame: str | None,
                   align: str | None = None) -> ApeConfig:
        """The evaluation settings; `align` other than the leaderboard's is for exploring only."""
        from lidarbench.pipeline.evaluation import ApeConfig

        return ApeConfig(align=align or self.align, extrinsic=self.extrinsic(manifest, sensor, frame),
                         diverged_rule=self.diverged_rule)

    def score(self, manifest: Manifest, reference: Trajectory, estimate: Trajectory, sensor: str | None,
              frame: str | None, align: str | None = None) -> BenchmarkScore:
        """APE of `estimate` against `reference` (this benchmark's ground truth, see `ground_truth.load()`).
        Raises EvaluationError when nothing can be matched."""
        from lidarbench.pipeline.evaluation import evaluate_ape

        result = evaluate_ape(reference, estimate, self.ape_config(manifest, sensor, frame, align))
        diverged = bool(result.diverged)
        stats = result.stats

        def figure(name: str) -> float | None:
            return None if diverged else _finite(stats.get(name))

        return BenchmarkScore(result, figure("mean"), figure("std"), figure("rmse"), float(result.coverage),
                              int(result.matched), diverged, result.diverged_reason, [str(w) for w in result.warnings])


def benchmark(manifest: Manifest, sequence: str, twin: TwinSequence | None) -> Benchmark:
    """The benchmark of a manifest sequence (`twin` None) or of a digital-twin sequence. Raises NotScorable
    for a manifest sequence without ground truth, UnknownSequence for an unknown name."""
    if twin is not None:
        run = twin.run
        gt = GroundTruthRef(run.truth, "tum", f"sequences/{twin.name}/{run.truth.name}", TWIN_GT_KIND)
        return Benchmark(twin.name, gt, run.extrinsic_set(manifest), twin=True)
    try:
        seq = manifest.sequence(sequence)
    except KeyError as exc:
        raise UnknownSequence(str(exc.args[0])) from None
    if not seq.ground_truth.files:
        raise NotScorable(f"sequence {seq.name} has no ground truth in the dataset, so it cannot be scored; "
                          "pick a sequence with ground truth (see GET /api/sequences)")
    first = seq.ground_truth.files[0]
    gt = GroundTruthRef(manifest.resolve(first.path), first.format, first.path, seq.ground_truth.kind)
    return Benchmark(seq.name, gt, manifest_set(manifest, "published"), twin=False)


def benchmark_in(manifest: Manifest, data_dir: Path | DataDir, sequence: str) -> Benchmark:
    """`benchmark` with the twin looked up in the data directory by pipeline.sequence's rules."""
    data = data_dir if isinstance(data_dir, DataDir) else DataDir(Path(data_dir))
    return benchmark(manifest, sequence, data.twin(manifest, sequence))


def _finite(value: Any) -> float | None:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if np.isfinite(out) else None
