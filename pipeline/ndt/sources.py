"""Where scans and initial poses come from: a bag's lidar stream, or a folder of PCD/PLY scans
with a TUM file of initial guesses."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.geometry import pose_matrices, pose_matrix
from lidarbench.pipeline.ndt.config import NdtConfig
from lidarbench.pipeline.ndt.sequence import LocalizationResult, localize_each, localize_sequence
from lidarbench.pipeline.ndt.voxel_map import NdtMap
from lidarbench.pipeline.pointcloud import read_points, scan_files
from lidarbench.pipeline.progress import Progress
from lidarbench.pipeline.trajectory.core import Trajectory


@dataclass(frozen=True)
class InitialPose:
    """A starting pose and where it came from (for messages)."""

    pose: np.ndarray
    source: str
    warning: str = ""


def bag_scans(bag: Any, sensor: str = "OS0") -> Iterator[tuple]:
    """(header stamp, xyz[, per-point times]) of every points message of `sensor`, in record order;
    the times (s after the stamp) come with drivers that publish them, for deskewing."""
    for frame in bag.frames(sensors=[sensor], roles=("points",)):
        if frame.has_time:
            yield frame.stamp, frame.xyz(), frame.points["time"].ravel()
        else:
            yield frame.stamp, frame.xyz()


def initial_from_trajectory(traj: Trajectory, stamp: float, source: str) -> InitialPose:
    """The pose of `traj` nearest in time to `stamp`."""
    i = int(np.argmin(np.abs(traj.stamps - stamp))) if traj.has_stamps else 0
    pose = pose_matrix(traj.positions[i], traj.quaternions[i])
    return InitialPose(pose, f"{source} (pose at {traj.stamps[i]:.3f} s)")


def initial_from_bag(bag: Any, sensor: str = "OS0") -> InitialPose:
    """The lidar's pose at its first scan from the MOCAP pose nearest in time (MOCAP poses are of
    base_link), else from the first GNSS fix (ENU position, no heading: identity base
    orientation), else identity; base_link poses are carried to the lidar with its published
    extrinsic. This is the lidar's pose in the map frame when the map is in the MOCAP/GNSS frame."""
    extrinsic = bag.manifest.extrinsic(sensor).matrix()
    first = float(bag.stamps(sensor)[0]) if bag.has(sensor) and bag.count(sensor) else bag.start
    if bag.has("MOCAP", "pose"):
        f = bag.frame_at("MOCAP", first, "pose")
        base = pose_matrix(f.position, f.quaternion_xyzw)
        return InitialPose(base @ extrinsic, f"MOCAP pose at {f.stamp:.3f} s ({f.topic}) with the {sensor} extrinsic")
    if bag.has("GNSS", "fix"):
        f = bag.frame("GNSS", 0, "fix")
        base = np.eye(4)
        base[:3, 3] = f.enu
        note = "GNSS gives no heading: initial orientation is the identity"
        return InitialPose(base @ extrinsic, f"first GNSS fix ({f.topic})", note)
    return InitialPose(np.eye(4), "identity", "no --init, MOCAP pose or GNSS fix: starting from the identity pose")


def localize_bag(
    ndt_map: NdtMap,
    bag: Any,
    sensor: str = "OS0",
    initial: InitialPose | None = None,
    config: NdtConfig | None = None,
    progress: Progress | None = None,
) -> LocalizationResult:
    """Sequential localisation of a bag's `sensor` scans (stamps: the messages' header stamps)."""
    start = initial or initial_from_bag(bag, sensor)
    if progress is not None and start.warning:
        progress.log(f"warning: {start.warning}")
    return localize_sequence(ndt_map, bag_scans(bag, sensor), start.pose, config, progress, total=bag.count(sensor))


def folder_stamps(files: list[Path], first_stamp: float, rate_hz: float) -> np.ndarray:
    """Scan stamps for sequential folder mode: the file names when they are all increasing numbers
    (e.g. 1634567890.123.pcd), else first_stamp + i / rate_hz."""
    try:
        named = np.array([float(f.stem) for f in files])
    except ValueError:
        named = None
    if named is not None and (len(named) == 1 or np.all(np.diff(named) > 0)):
        return named
    return first_stamp + np.arange(len(files)) / rate_hz


def localize_folder(
    ndt_map: NdtMap,
    folder: str | Path,
    init: Trajectory,
    config: NdtConfig | None = None,
    progress: Progress | None = None,
    rate_hz: float = 10.0,
) -> LocalizationResult:
    """Localise the PCD/PLY scans of `folder` (file-name order). `init` holds either one pose per
    scan (each scan's initial guess; output stamps are init's) or a single pose (sequential mode
    from it; stamps from folder_stamps)."""
    files = scan_files(folder)
    if len(init) == len(files):
        initials = list(pose_matrices(init.positions, init.quaternions))
        scans = ((float(s), read_points(f)) for s, f in zip(init.stamps, files, strict=True))
        return localize_each(ndt_map, scans, initials, config, progress)
    if len(init) == 1:
        stamps = folder_stamps(files, float(init.stamps[0]), rate_hz)
        first = pose_matrix(init.positions[0], init.quaternions[0])
        scans = ((float(s), read_points(f)) for s, f in zip(stamps, files, strict=True))
        return localize_sequence(ndt_map, scans, first, config, progress, total=len(files))
    raise ValueError(
        f"{folder}: {len(files)} scans but the initial-pose file has {len(init)} poses "
        "(give one pose per scan, or a single pose for sequential mode)"
    )
