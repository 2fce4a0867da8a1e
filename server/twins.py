"""Digital-twin sequences as the server lists them: a folder <data>/sequences/<Name>/ that pipeline.sequence
recognises as a twin sequence (a complete twin run, a free name), shown with a manifest-shaped Sequence entry.

A twin is listed, scored and ranked like a manifest sequence, but with its own truth: how it is scored (the
twin's exact base_link trajectory, the extrinsics it simulated) is pipeline.benchmark.policy's rule."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from lidarbench.pipeline.benchmark.policy import TWIN_GT_KIND
from lidarbench.pipeline.manifest import GroundTruth, GroundTruthFile, Manifest, Sequence
from lidarbench.pipeline.sequence import DataDir, TwinSequence

TWIN_RELEASE = "digital twin"  # shown where a manifest sequence shows "previous" / "enhanced"


@dataclass(frozen=True)
class Twin:
    name: str  # the folder name, the sequence's name on the server
    source: TwinSequence
    sequence: Sequence = field(repr=False)

    @property
    def folder(self) -> Path:
        return self.source.folder.path

    @property
    def config(self) -> dict[str, Any]:
        """The SimConfig as recorded in the .sim.json."""
        return self.source.run.config

    @property
    def derived(self) -> dict[str, Any]:
        return self.source.run.derived

    @property
    def files(self) -> dict[str, Path]:
        """pipeline.twin.config.output_paths: bag, trajectory, mesh, extrinsics, config."""
        return self.source.run.files

    @property
    def environment(self) -> str:
        return self.source.run.environment

    @property
    def truth(self) -> Path:
        return self.source.run.truth

    @property
    def extrinsics(self) -> Path:
        return self.source.run.extrinsics

    @property
    def sensors(self) -> list[str]:
        return self.source.run.sensors

    def summary(self) -> str:
        return describe(self.config, self.derived)


@dataclass(frozen=True)
class TwinScan:
    twins: list[Twin]
    ignored: list[str]  # why a folder with a twin run is not a twin sequence, one message each


def find_twins(data_dir: Path, manifest: Manifest) -> TwinScan:
    """Every twin sequence under <data>/sequences/ (pipeline.sequence's rules)."""
    scan = DataDir(Path(data_dir)).twins(manifest)
    return TwinScan([_twin(t) for t in scan.twins], list(scan.ignored))


def describe(config: dict[str, Any], derived: dict[str, Any]) -> str:
    """One line of the sim config: scene, seeds, duration, lidars, resolution, extrinsics, reference streams."""
    scene = config.get("scene") or {}
    streams = [s for s, on in (("MOCAP", derived.get("mocap")), ("GNSS", derived.get("gnss"))) if on]
    return (f"digital twin of the {scene.get('name')} scene (scene seed {scene.get('seed')}, run seed "
            f"{config.get('seed')}): {float(config.get('duration_s', 0)):g} s, lidars "
            f"{', '.join(config.get('sensors') or [])}, Ouster {config.get('resolution')}, "
            f"{config.get('extrinsics')} extrinsics" + (f", {' and '.join(streams)}" if streams else ""))


def _twin(source: TwinSequence) -> Twin:
    run, name = source.run, source.name
    truth = GroundTruthFile.model_construct(
        path=f"sequences/{name}/{run.truth.name}", sha256="", format="tum", poses=0,
        notes=["exact platform trajectory of the digital twin (base_link)"])
    # Manifest-shaped, so the pages and the leaderboard treat the twin like any sequence; built without
    # validation since its release and ground-truth kind are not the real dataset's.
    sequence = Sequence.model_construct(
        name=name, release=TWIN_RELEASE,
        date=datetime.fromtimestamp(_mtime(run.sim_json), timezone.utc).strftime("%Y-%m-%d"),
        size_gb=_size(run.bag) / 1e9, duration_s=float(run.config.get("duration_s", 0.0)),
        environment=run.environment, description=describe(run.config, run.derived), bag_url="",
        bag_compressed=False, ground_truth=GroundTruth.model_construct(kind=TWIN_GT_KIND, files=[truth],
                                                                       frame="base_link"))
    return Twin(name, source, sequence)


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:  # removed since the listing
        return 0.0


def _size(path: Path) -> int:
    if path.is_dir():  # a ROS 2 bag folder
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size
