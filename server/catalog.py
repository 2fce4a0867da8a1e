"""Sequences as the server shows them: the manifest's entry (or a digital twin's, see server.twins), the
admin settings, and the local artifacts found under <data>/sequences/<Name>/ (bags, built maps, generated
ground truth, calibration; found by pipeline.sequence's rules)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lidarbench.pipeline.benchmark.policy import Benchmark, benchmark
from lidarbench.pipeline.manifest import Manifest, Sequence
from lidarbench.pipeline.sequence import SequenceDir
from lidarbench.server.models import SequenceSetting
from lidarbench.server.twins import TWIN_RELEASE, Twin, find_twins
from sqlalchemy import select
from sqlalchemy.orm import Session


@dataclass(frozen=True)
class LocalArtifacts:
    bags: list[str]
    maps: list[str]
    ground_truth: list[str]
    calibration: list[str]


@dataclass(frozen=True)
class Catalog:
    """The manifest's sequences, then the digital twins found under <data>/sequences/ (read per request:
    a twin simulated while the server runs appears without a restart)."""

    manifest: Manifest
    twins: list[Twin] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)

    @classmethod
    def load(cls, manifest: Manifest, data_dir: Path) -> Catalog:
        scan = find_twins(data_dir, manifest)
        return cls(manifest, scan.twins, scan.ignored)

    @property
    def sequences(self) -> list[Sequence]:
        return [*self.manifest.sequences, *(t.sequence for t in self.twins)]

    def twin(self, name: str) -> Twin | None:
        """The twin of that name; None for a manifest sequence or an unknown name."""
        return next((t for t in self.twins if t.name.lower() == name.lower()), None)

    def sequence(self, name: str) -> Sequence:
        try:
            return self.manifest.sequence(name)
        except KeyError as e:
            twin = self.twin(name)
            if twin is not None:
                return twin.sequence
            if not self.twins:
                raise
            raise KeyError(f"{e.args[0]}; digital twins: {', '.join(t.name for t in self.twins)}") from None

    def benchmark(self, name: str) -> Benchmark:
        """How the sequence is scored (pipeline.benchmark.policy); NotScorable without ground truth."""
        twin = self.twin(name)
        return benchmark(self.manifest, name, twin.source if twin is not None else None)

    def find(self, name: str) -> Sequence | None:
        try:
            return self.sequence(name)
        except KeyError:
            return None


def local_artifacts(data_dir: Path, name: str) -> LocalArtifacts:
    folder = SequenceDir(Path(data_dir) / "sequences" / name)
    calibration = sorted({*folder.calibrations(), *folder.extrinsics_files()})
    return LocalArtifacts(*([str(p) for p in paths] for paths in (folder.bags(), folder.maps(),
                                                                   folder.ground_truth(), calibration)))


def hidden_sequences(session: Session) -> set[str]:
    rows = session.scalars(select(SequenceSetting.name).where(SequenceSetting.hidden_ground_truth.is_(True)))
    return {name.lower() for name in rows}


def is_hidden(session: Session, name: str) -> bool:
    return name.lower() in hidden_sequences(session)


def set_hidden(session: Session, seq: Sequence, hidden: bool) -> None:
    row = session.get(SequenceSetting, seq.name) or SequenceSetting(name=seq.name)
    row.hidden_ground_truth = hidden
    session.add(row)
    session.commit()


def scorable(seq: Sequence) -> bool:
    return bool(seq.ground_truth.files)


def is_twin(seq: Sequence) -> bool:
    return seq.release == TWIN_RELEASE


def modality(manifest: Manifest, sensor: str) -> str:
    try:
        return manifest.sensor(sensor).type
    except KeyError:
        return "unknown"


def lidar_keys(manifest: Manifest) -> list[str]:
    return [s.key for s in manifest.sensors if s.is_lidar]
