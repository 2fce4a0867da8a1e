"""Sequences as the server shows them: the manifest's entry, the admin settings, and the local
artifacts found under <data>/sequences/<Name>/ (bags, built maps, generated ground truth, calibration)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from pipeline.manifest import Manifest, Sequence
from server.models import SequenceSetting

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
MAP_SUFFIXES = (".pcd", ".ply")


@dataclass(frozen=True)
class LocalArtifacts:
    bags: list[str]
    maps: list[str]
    ground_truth: list[str]
    calibration: list[str]


def local_artifacts(data_dir: Path, name: str) -> LocalArtifacts:
    root = data_dir / "sequences" / name
    if not root.is_dir():
        return LocalArtifacts([], [], [], [])
    files = sorted(p for p in root.rglob("*") if p.is_file())
    rel = [p.relative_to(root) for p in files]
    bags = [str(r) for r in rel if r.suffix in BAG_SUFFIXES]
    bags += sorted({str(r.parent) for r in rel if r.name == "metadata.yaml"})  # ROS 2 bag folders
    # *.scene.ply is the digital twin's truth mesh, not a point-cloud map
    maps = [str(r) for r in rel if r.suffix in MAP_SUFFIXES and not r.name.endswith(".scene.ply")]
    gt = [str(r) for r in rel if r.suffix == ".tum" and ("ground" in str(r).lower() or "gt" in r.stem.lower())]
    calib = [str(r) for r in rel if r.suffix == ".urdf" or (r.suffix == ".json" and
                                                           ("extrinsic" in r.name or "calibration" in r.name))]
    return LocalArtifacts(bags, maps, gt, calib)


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


def modality(manifest: Manifest, sensor: str) -> str:
    try:
        return manifest.sensor(sensor).type
    except KeyError:
        return "unknown"


def lidar_keys(manifest: Manifest) -> list[str]:
    return [s.key for s in manifest.sensors if s.is_lidar]
