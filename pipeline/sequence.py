"""What a sequence folder holds, found by one set of rules (the server, the jobs and the viewer all use these).

A data directory keeps one folder per sequence, `<data>/sequences/<Name>/`, holding any of:

* bags: `*.bag` files, ROS 2 bag folders (a folder with `metadata.yaml`; the `.db3`/`.mcap` files inside it are
  part of that bag) and lone `.db3`/`.mcap` files;
* built maps: `*.pcd` / `*.ply` point clouds, except a twin run's scene mesh and the clouds in a `scans/`
  folder (input scans of a localisation, not a map);
* generated ground truth: `.tum` files whose name starts with `groundtruth`, `ground_truth` or `gt`
  (what the groundtruth job writes: jobs/<id>/groundtruth.tum);
* calibrations: `calibration*.json` (what `lidarbench calibrate` writes) and `.urdf` files;
* digital-twin runs: the files `pipeline.twin.config.output_paths` spells, complete when the `.sim.json`
  (written last) and every file it names exist.

Where one file of a kind is wanted (the bag to open, the map to show), it is the NEWEST one (modification
time; ties broken by path), so the result of the latest job wins.

A folder is a *twin sequence* (listed, browsed and scored as a sequence of its own, with the twin's truth and
extrinsics) when it holds a complete twin run and its name is free: a folder named like a manifest sequence
is that sequence's local data (e.g. a twin bag dropped into sequences/Indoor06/ to test a job), and the name
must fit the benchmark's tables (`twin_name_problem`)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lidarbench.pipeline.bags.kinds import BAG_SUFFIXES
from lidarbench.pipeline.manifest import Manifest

if TYPE_CHECKING:
    from lidarbench.pipeline.calibration.extrinsics import ExtrinsicSet
    from lidarbench.pipeline.trajectory.core import Trajectory

CLOUD_SUFFIXES = (".pcd", ".ply")
GROUND_TRUTH_PREFIXES = ("groundtruth", "ground_truth", "gt")
SCANS_FOLDER = "scans"
MAX_NAME = 40  # the sequence columns of the server's database are String(40)
RESERVED = ("overall",)  # the leaderboard's name for the ranking over all sequences


@dataclass(frozen=True)
class TwinRun:
    """One complete digital-twin run: its files (keys of `output_paths`: bag, trajectory, mesh, extrinsics,
    config) and what its .sim.json records (`config`: the SimConfig as a dict; `derived`: phases, still
    intervals, ..., plus "mocap"/"gnss" flags)."""

    files: dict[str, Path]
    config: dict[str, Any] = field(repr=False)
    derived: dict[str, Any] = field(repr=False)
    environment: str = "indoor"

    @property
    def bag(self) -> Path:
        return self.files["bag"]

    @property
    def truth(self) -> Path:
        """The exact base_link trajectory (TUM), the twin's ground truth."""
        return self.files["trajectory"]

    @property
    def mesh(self) -> Path:
        return self.files["mesh"]

    @property
    def extrinsics(self) -> Path:
        return self.files["extrinsics"]

    @property
    def sim_json(self) -> Path:
        return self.files["config"]

    @property
    def sensors(self) -> list[str]:
        """The lidar keys the twin simulated."""
        return list(self.config.get("sensors") or [])

    def load_truth(self) -> Trajectory:
        from lidarbench.pipeline.trajectory.read import parse_trajectory

        return parse_trajectory(self.truth.read_bytes(), self.truth.name, "tum").trajectory

    def extrinsic_set(self, manifest: Manifest) -> ExtrinsicSet:
        """sensor key -> sensor->base_link as simulated (only the simulated lidars)."""
        from lidarbench.pipeline.calibration.extrinsics import read_extrinsics

        return read_extrinsics(self.extrinsics, manifest)

    @classmethod
    def read(cls, sim_json: Path) -> TwinRun | None:
        """The run a .sim.json describes, or None when it is unreadable or names files that are missing."""
        from lidarbench.pipeline.errors import LidarbenchError
        from lidarbench.pipeline.twin.config import SimConfig, output_paths

        try:
            doc = json.loads(Path(sim_json).read_text(encoding="utf-8"))
            config = SimConfig.from_dict(doc["config"])
        except (OSError, ValueError, KeyError, TypeError, LidarbenchError):
            return None
        files = output_paths(config, Path(sim_json).parent)
        if files["config"] != Path(sim_json) or not all(p.exists() for p in files.values()):
            return None
        derived = {**dict(doc.get("derived") or {}), "mocap": config.with_mocap, "gnss": config.with_gnss}
        return cls(files, config.to_dict(), derived, config.environment)


def twin_run_beside(bag_path: Path) -> TwinRun | None:
    """The complete twin run whose bag this is (its .sim.json beside it), else None."""
    from lidarbench.pipeline.twin.config import files_beside

    sim_json = files_beside(Path(bag_path))["config"]
    run = TwinRun.read(sim_json) if sim_json.exists() else None
    return run if run is not None and run.bag == Path(bag_path) else None


@dataclass(frozen=True)
class SequenceDir:
    """One folder <data>/sequences/<Name>/ and what it holds (see the module doc). Listings are paths relative
    to the folder, sorted; read once per instance (make a new one to see new files)."""

    path: Path

    @property
    def name(self) -> str:
        return self.path.name

    @cached_property
    def _files(self) -> list[Path]:
        if not self.path.is_dir():
            return []
        return sorted(p.relative_to(self.path) for p in self.path.rglob("*") if p.is_file())

    @cached_property
    def _ros2_folders(self) -> list[Path]:
        return sorted({r.parent for r in self._files if r.name == "metadata.yaml"})

    def _in_ros2_bag(self, rel: Path) -> bool:
        return any(folder in rel.parents for folder in self._ros2_folders)

    def bags(self) -> list[Path]:
        lone = [r for r in self._files if r.suffix in BAG_SUFFIXES and not self._in_ros2_bag(r)]
        return sorted([*lone, *self._ros2_folders])

    def maps(self) -> list[Path]:
        from lidarbench.pipeline.twin.config import RUN_FILES

        return [r for r in self._files if r.suffix.lower() in CLOUD_SUFFIXES
                and not r.name.endswith(RUN_FILES["mesh"]) and SCANS_FOLDER not in r.parts[:-1]]

    def ground_truth(self) -> list[Path]:
        """Generated ground truth (not a twin's exact truth, see `twin`)."""
        return [r for r in self._files if r.suffix == ".tum" and r.name.lower().startswith(GROUND_TRUTH_PREFIXES)]

    def calibrations(self) -> list[Path]:
        """calibration*.json and .urdf files (a twin run's extrinsics JSON is listed with the twin)."""
        return [r for r in self._files
                if r.suffix == ".urdf" or (r.suffix == ".json" and r.name.startswith("calibration"))]

    def extrinsics_files(self) -> list[Path]:
        """Every JSON whose name says it holds extrinsics: calibrations and twin runs' *.extrinsics.json."""
        return [r for r in self._files if r.suffix == ".json" and ("extrinsic" in r.name or
                                                                   r.name.startswith("calibration"))]

    @cached_property
    def twin_runs(self) -> list[TwinRun]:
        """The complete twin runs in the folder itself (not in job folders), oldest first."""
        sims = sorted(self.path.glob("*.sim.json"), key=_mtime) if self.path.is_dir() else []
        return [run for run in (TwinRun.read(p) for p in sims) if run is not None]

    def twin(self) -> TwinRun | None:
        """The newest complete twin run in the folder, if any."""
        return self.twin_runs[-1] if self.twin_runs else None

    def newest_twin_sim_json(self) -> Path | None:
        """The newest *.sim.json, complete or not (to explain why a folder is not a twin)."""
        sims = sorted(self.path.glob("*.sim.json"), key=_mtime) if self.path.is_dir() else []
        return sims[-1] if sims else None

    # --- the one file of a kind --------------------------------------------------------------------------

    def bag(self) -> Path | None:
        return self._newest(self.bags())

    def map(self) -> Path | None:
        """The newest map named like one (map.pcd, prior_map.ply, ...), else the newest cloud."""
        maps = self.maps()
        return self._newest([m for m in maps if "map" in m.name.lower()] or maps)

    def generated_ground_truth(self) -> Path | None:
        return self._newest(self.ground_truth())

    def calibration(self) -> Path | None:
        """The newest calibration.json."""
        return self._newest([r for r in self.calibrations() if r.name == "calibration.json"])

    def _newest(self, found: list[Path]) -> Path | None:
        if not found:
            return None
        return max((self.path / r for r in found), key=lambda p: (_mtime(p), str(p)))


@dataclass(frozen=True)
class TwinSequence:
    """A folder listed as a digital-twin sequence: its name (the folder's) and its newest complete run."""

    name: str
    folder: SequenceDir
    run: TwinRun


@dataclass(frozen=True)
class TwinScan:
    twins: list[TwinSequence] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)  # why a folder with a twin run is not a twin sequence


@dataclass(frozen=True)
class DataDir:
    """The data directory: <root>/sequences/<Name>/ per sequence (names case-insensitive)."""

    root: Path

    @property
    def sequences_root(self) -> Path:
        return Path(self.root) / "sequences"

    def folders(self) -> list[SequenceDir]:
        root = self.sequences_root
        return [SequenceDir(p) for p in sorted(root.iterdir()) if p.is_dir()] if root.is_dir() else []

    def folder(self, name: str) -> SequenceDir | None:
        """The folder of a sequence (case-insensitive), None when there is none."""
        return next((f for f in self.folders() if f.name.lower() == name.lower()), None)

    def twins(self, manifest: Manifest) -> TwinScan:
        """Every folder that is a twin sequence (see the module doc), and why others with a run are not."""
        scan = TwinScan()
        dataset = {s.name.lower() for s in manifest.sequences}
        taken = set(dataset)
        for folder in self.folders():
            newest = folder.newest_twin_sim_json()
            if newest is None:
                continue
            reason = twin_name_problem(folder.name, dataset, taken)
            run = None if reason else TwinRun.read(newest)
            if run is None:
                scan.ignored.append(f"{folder.path}: not a digital-twin sequence: "
                                    + (reason or f"{newest.name} is unreadable or names files that are missing"))
                continue
            taken.add(folder.name.lower())
            scan.twins.append(TwinSequence(folder.name, folder, run))
        return scan

    def twin(self, manifest: Manifest, name: str) -> TwinSequence | None:
        """The twin sequence of that name; None for a manifest sequence, an unknown name or a folder whose
        name is not free."""
        return next((t for t in self.twins(manifest).twins if t.name.lower() == name.lower()), None)


def twin_name_problem(name: str, dataset: set[str], taken: set[str]) -> str | None:
    """Why a folder with a twin run cannot be a twin sequence of that name (None: it can)."""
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


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:  # removed since the listing (a simulation starting over in that folder)
        return 0.0
