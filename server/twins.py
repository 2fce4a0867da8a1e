"""Digital-twin sequences: a folder <data>/sequences/<Name>/ that holds a complete twin run (its *.sim.json,
which the simulation writes last, and every file that run names: bag, base_link TUM, scene mesh, extrinsics).

A twin is listed, scored and ranked like a manifest sequence, but with its own truth: the ground truth is the
exact platform trajectory (*.base_link.tum) and a sensor's extrinsic is the one the twin really used
(*.extrinsics.json), not the manifest's. Manifest names come first: a folder named like a manifest sequence
(e.g. a twin bag dropped into sequences/Indoor06/ to test a job) is that sequence's local data, not a twin."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.errors import LidarbenchError
from lidarbench.pipeline.manifest import GroundTruth, GroundTruthFile, Manifest, Sequence

TWIN_RELEASE = "digital twin"  # shown where a manifest sequence shows "previous" / "enhanced"
TWIN_GT_KIND = "twin truth"
MAX_NAME = 40  # the sequence columns of the database are String(40)
RESERVED = ("overall",)  # the leaderboard's name for the ranking over all sequences


@dataclass(frozen=True)
class Twin:
    name: str  # the folder name, the sequence's name on the server
    folder: Path
    config: dict[str, Any]  # the SimConfig as recorded in the .sim.json
    derived: dict[str, Any]
    files: dict[str, Path]  # pipeline.twin.output_paths: bag, trajectory, mesh, extrinsics, config
    environment: str
    sequence: Sequence = field(repr=False)

    @property
    def truth(self) -> Path:
        return self.files["trajectory"]

    @property
    def extrinsics(self) -> Path:
        return self.files["extrinsics"]

    @property
    def sensors(self) -> list[str]:
        return list(self.config.get("sensors") or [])

    def summary(self) -> str:
        return describe(self.config, self.derived)

    def load_ground_truth(self) -> Any:
        """The exact base_link trajectory (a pipeline Trajectory)."""
        from lidarbench.pipeline.trajectory.read import parse_trajectory

        return parse_trajectory(self.truth.read_bytes(), self.truth.name, "tum").trajectory

    def extrinsic(self, manifest: Manifest, sensor: str) -> np.ndarray:
        """sensor -> base_link as simulated; KeyError when the twin did not simulate that lidar."""
        from lidarbench.pipeline.calibration import load_extrinsics

        name = manifest.sensor(sensor).name
        used = load_extrinsics(self.extrinsics, manifest)
        if name not in used:
            raise KeyError(f"the digital twin {self.name} has no {sensor} (it simulated {', '.join(self.sensors)})")
        return used[name]


@dataclass(frozen=True)
class TwinScan:
    twins: list[Twin]
    ignored: list[str]  # why a folder with a twin run is not a twin sequence, one message each


def find_twins(data_dir: Path, manifest: Manifest) -> TwinScan:
    """Every complete twin run under <data>/sequences/ whose folder name is free (see the module doc)."""
    root = Path(data_dir) / "sequences"
    twins: list[Twin] = []
    ignored: list[str] = []
    dataset = {s.name.lower() for s in manifest.sequences}
    taken = set(dataset)
    for folder in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        runs = sorted(folder.glob("*.sim.json"), key=_mtime)  # several runs in one folder: the newest
        if not runs:
            continue
        reason = _name_problem(folder.name, dataset, taken)
        twin = None if reason else _read_twin(folder, runs[-1])
        if twin is None:
            ignored.append(f"{folder}: not a digital-twin sequence: "
                           + (reason or f"{runs[-1].name} is unreadable or names files that are missing"))
            continue
        taken.add(folder.name.lower())
        twins.append(twin)
    return TwinScan(twins, ignored)


def describe(config: dict[str, Any], derived: dict[str, Any]) -> str:
    """One line of the sim config: scene, seeds, duration, lidars, resolution, extrinsics, reference streams."""
    scene = config.get("scene") or {}
    streams = [s for s, on in (("MOCAP", derived.get("mocap")), ("GNSS", derived.get("gnss"))) if on]
    return (f"digital twin of the {scene.get('name')} scene (scene seed {scene.get('seed')}, run seed "
            f"{config.get('seed')}): {float(config.get('duration_s', 0)):g} s, lidars "
            f"{', '.join(config.get('sensors') or [])}, Ouster {config.get('resolution')}, "
            f"{config.get('extrinsics')} extrinsics" + (f", {' and '.join(streams)}" if streams else ""))


def _name_problem(name: str, dataset: set[str], taken: set[str]) -> str | None:
    if name.lower() in dataset:
        return (f"{name} is a sequence of the dataset manifest, so this folder is that sequence's local data; "
                "move the twin run to a folder of its own (e.g. sequences/Twin-<Scene>/) to list it as a twin")
    if name.lower() in RESERVED:
        return f"{name} is reserved (the leaderboard's ranking over all sequences)"
    if name.lower() in taken:
        return f"another folder already uses the name {name} (names are case-insensitive)"
    if len(name) > MAX_NAME:
        return f"the folder name is longer than {MAX_NAME} characters"
    return None


def _read_twin(folder: Path, sim_json: Path) -> Twin | None:
    from lidarbench.pipeline.twin.config import SimConfig
    from lidarbench.pipeline.twin.simulate import output_paths

    try:
        doc = json.loads(sim_json.read_text(encoding="utf-8"))
        config = SimConfig.from_dict(doc["config"])
    except (OSError, ValueError, KeyError, TypeError, LidarbenchError):
        return None
    files = output_paths(config, folder)
    if files["config"] != sim_json or not all(p.exists() for p in files.values()):
        return None
    derived = {**dict(doc.get("derived") or {}), "mocap": config.with_mocap, "gnss": config.with_gnss}
    recorded = config.to_dict()
    truth = GroundTruthFile.model_construct(
        path=f"sequences/{folder.name}/{files['trajectory'].name}", sha256="", format="tum", poses=0,
        notes=["exact platform trajectory of the digital twin (base_link)"])
    # Manifest-shaped, so the pages and the leaderboard treat the twin like any sequence; built without
    # validation since its release and ground-truth kind are not the real dataset's.
    sequence = Sequence.model_construct(
        name=folder.name, release=TWIN_RELEASE,
        date=datetime.fromtimestamp(sim_json.stat().st_mtime, timezone.utc).strftime("%Y-%m-%d"),
        size_gb=_size(files["bag"]) / 1e9, duration_s=float(config.duration_s), environment=config.environment,
        description=describe(recorded, derived), bag_url="", bag_compressed=False,
        ground_truth=GroundTruth.model_construct(kind=TWIN_GT_KIND, files=[truth], frame="base_link"))
    return Twin(folder.name, folder, recorded, derived, files, config.environment, sequence)


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:  # removed since the listing (a simulation starting over in that folder)
        return 0.0


def _size(path: Path) -> int:
    if path.is_dir():  # a ROS 2 bag folder
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size
