"""The ground truth's dense final map: every spinning-lidar scan at its localised (NDT) pose, and the solid-state
lidar's frames at the pose of the spinning lidar at each point's time, each deskewed by the gyro, accumulated as
voxel means, then free-space carving (people walking past go) and the denoise surface projection (which averages
the 2 cm range noise of many scans to a few mm).

The prior map (Algorithm 1: Avia still submaps and an OS0 fill from keyframes) only has to be good enough for NDT to
lock on to; once every scan has a mm-accurate pose, the whole recording is the map. On hall/303 (15 s realistic
twin) the prior map held 53 % of the true surface the lidars hit: its OS0 fill registers every 5th frame and adds
only what is 10 cm or more from the Avia map (bench/completeness_diagnosis.py)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.mapping.carve import RangeImage, carve_free_space
from lidarbench.pipeline.mapping.config import CarveConfig, DenoiseConfig
from lidarbench.pipeline.mapping.denoise import denoise
from lidarbench.pipeline.progress import Progress, silent
from scipy.spatial.transform import Rotation

_BITS = 21  # per axis of a packed voxel key: +-2^20 voxels, 10 km at 1 cm
_HALF = 1 << (_BITS - 1)


@dataclass
class DenseConfig:
    """Which scans make the dense map and how they are cleaned."""

    enabled: bool = True
    # the solid-state lidar's frames too, moving ones included, at the spinning lidar's pose at each point's time
    # ('' for the spinning lidar alone)
    solid_state: str = "Avia"
    min_range: float = 0.5  # m, nearer returns are the platform and its operator
    max_range: float = 100.0
    voxel: float = 0.01  # m, edge of the running-mean accumulator
    flush_points: int = 4_000_000  # points buffered before they are reduced to voxel means (bounds memory)
    carve_every: int = 5  # every n-th spinning-lidar scan's range image votes in the free-space carving
    carve: CarveConfig = field(default_factory=CarveConfig)
    denoise: DenoiseConfig = field(default_factory=DenoiseConfig)


@dataclass(frozen=True)
class ScanPoses:
    """Localised spinning-lidar scans: stamps (N,), sensor -> map poses (N, 4, 4), and which ones to use."""

    stamps: np.ndarray
    poses: np.ndarray
    usable: np.ndarray

    def velocities(self) -> np.ndarray:
        """(N, 3) velocity of each scan's sensor in its own frame, by central differences of the positions."""
        n = len(self.stamps)
        if n < 2:
            return np.zeros((n, 3))
        lo, hi = np.clip(np.arange(n) - 1, 0, n - 1), np.clip(np.arange(n) + 1, 0, n - 1)
        dt = np.maximum(self.stamps[hi] - self.stamps[lo], 1e-6)[:, None]
        world = (self.poses[hi, :3, 3] - self.poses[lo, :3, 3]) / dt
        return np.einsum("nji,nj->ni", self.poses[:, :3, :3], world)


class VoxelAccumulator:
    """Running means of points per voxel: buffered chunks reduced to (key, count, sum) once they hold
    `flush_points`, all reductions merged at the end (memory grows with the map, not with the returns)."""

    def __init__(self, voxel: float, flush_points: int) -> None:
        self.voxel = voxel
        self.flush_points = flush_points
        self._pending: list[np.ndarray] = []
        self._pending_n = 0
        self._reduced: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def add(self, points: np.ndarray) -> None:
        if len(points):
            self._pending.append(points)
            self._pending_n += len(points)
        if self._pending_n >= self.flush_points:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        points = np.concatenate(self._pending)
        self._pending, self._pending_n = [], 0
        cells = np.floor(points / self.voxel).astype(np.int64) + _HALF
        keys = (cells[:, 0] << (2 * _BITS)) | (cells[:, 1] << _BITS) | cells[:, 2]
        self._reduced.append(_reduce(keys, np.ones(len(keys)), points))

    def means(self) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) voxel means and (M,) counts."""
        self._flush()
        if not self._reduced:
            return np.empty((0, 3)), np.empty(0)
        keys, counts, sums = (np.concatenate(x) for x in zip(*self._reduced, strict=True))
        self._reduced = []
        keys, counts, sums = _reduce(keys, counts, sums)
        return sums / counts[:, None], counts


def _reduce(keys: np.ndarray, weights: np.ndarray, sums: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import pandas as pd

    inverse, uniques = pd.factorize(keys)
    m = len(uniques)
    total = np.bincount(inverse, weights=weights, minlength=m)
    s = np.stack([np.bincount(inverse, weights=sums[:, k], minlength=m) for k in range(3)], axis=1)
    return np.asarray(uniques), total, s


def _cropped(xyz: np.ndarray, times: np.ndarray, config: DenseConfig) -> tuple[np.ndarray, np.ndarray]:
    r2 = np.einsum("ij,ij->i", xyz, xyz)
    keep = (r2 >= config.min_range**2) & (r2 <= config.max_range**2)
    return xyz[keep], times[keep]


def _column_transforms(rotvecs: np.ndarray, offsets: np.ndarray, velocity: np.ndarray,
                       pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Per distinct point time: rotation (K, 3, 3) and translation (K, 3) from the sensor at that time to the map,
    for the sensor's rotation since `pose`'s stamp (`rotvecs`), velocity in its frame and time offsets."""
    rot = pose[:3, :3] @ Rotation.from_rotvec(rotvecs).as_matrix()
    trans = pose[:3, 3] + (offsets[:, None] * velocity[None, :]) @ pose[:3, :3].T
    return rot, trans


def _motion_rotvecs(gyro: Any, stamp: float, offsets: np.ndarray, poses: ScanPoses, i: int) -> np.ndarray:
    """Rotation vectors of the spinning lidar at `stamp + offsets` relative to scan i's pose: the gyro where it
    covers them, else the constant rotation rate between the neighbouring scans."""
    if gyro is not None and len(offsets) and gyro.covers(stamp + float(offsets.min()), stamp + float(offsets.max())):
        return gyro.rotvecs(stamp, offsets)
    n = len(poses.stamps)
    lo, hi = max(i - 1, 0), min(i + 1, n - 1)
    if hi == lo:
        return np.zeros((len(offsets), 3))
    rel = poses.poses[lo, :3, :3].T @ poses.poses[hi, :3, :3]
    rate = Rotation.from_matrix(rel).as_rotvec() / max(poses.stamps[hi] - poses.stamps[lo], 1e-6)
    return offsets[:, None] * rate[None, :]


def _to_map(xyz: np.ndarray, times: np.ndarray, stamp: float, poses: ScanPoses, i: int, velocity: np.ndarray,
            gyro: Any, mount: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """Points of a frame (sensor frame, per-point `times` after `stamp`) in the map, for the spinning lidar's scan
    i; `mount` (4x4, this sensor -> the spinning lidar) for another lidar on the same platform."""
    offsets, inverse = np.unique(stamp + times - poses.stamps[i], return_inverse=True)
    rot, trans = _column_transforms(_motion_rotvecs(gyro, poses.stamps[i], offsets, poses, i), offsets,
                                    velocity, poses.poses[i])  # fmt: skip
    if mount is not None:
        trans = trans + rot @ mount[:3, 3]
        rot = rot @ mount[:3, :3]
    return np.einsum("nij,nj->ni", rot[inverse], xyz) + trans[inverse]


def accumulate(bag: Any, spin: str, solid: str, poses: ScanPoses, mount: np.ndarray, gyro: Any,
               config: DenseConfig, progress: Progress) -> tuple[np.ndarray, np.ndarray, list[RangeImage]]:  # fmt: skip
    """Voxel means (M, 3), their counts and the carving range images of every localised scan of `spin` and,
    when `solid`, every frame of it (`mount`: solid -> spin)."""
    from lidarbench.pipeline.mapping.odometry import frame_xyz

    acc = VoxelAccumulator(config.voxel, config.flush_points)
    velocities = poses.velocities()
    views: list[RangeImage] = []
    sensors = [spin] + ([solid] if solid else [])
    total = sum(bag.count(s) for s in sensors)
    for done, (sensor, frame) in enumerate(_frames(bag, sensors)):
        progress.update("dense map", done / max(total, 1), f"{sensor} frame {done + 1}/{total}")
        xyz, times = _cropped(*frame_xyz(frame.points), config)
        if not len(xyz):
            continue
        stamp = float(frame.stamp)
        if sensor == spin:
            i = int(np.searchsorted(poses.stamps, stamp))
            if i >= len(poses.stamps) or abs(poses.stamps[i] - stamp) > 1e-6 or not poses.usable[i]:
                continue  # a scan NDT did not localise (flagged poor) adds nothing
            world = _to_map(xyz, times, stamp, poses, i, velocities[i], gyro)
            if config.carve.enabled and i % max(config.carve_every, 1) == 0:
                local = (world - poses.poses[i, :3, 3]) @ poses.poses[i, :3, :3]
                views.append(RangeImage.of(local, poses.poses[i], config.carve))
        else:
            i = _nearest_usable(poses, stamp + float(np.median(times)))
            if i < 0:
                continue
            world = _to_map(xyz, times, stamp, poses, i, velocities[i], gyro, mount)
        acc.add(world)
    means, counts = acc.means()
    progress.update("dense map", 1.0, f"{len(means)} voxels")
    return means, counts, views


def _frames(bag: Any, sensors: list[str]) -> Iterator[tuple[str, Any]]:
    for frame in bag.frames(sensors):
        yield frame.sensor, frame


def _nearest_usable(poses: ScanPoses, t: float) -> int:
    """The usable scan nearest in time to `t` within one scan period, -1 when there is none."""
    good = np.flatnonzero(poses.usable)
    if not len(good):
        return -1
    j = int(np.argmin(np.abs(poses.stamps[good] - t)))
    period = float(np.median(np.diff(poses.stamps))) if len(poses.stamps) > 1 else 0.1
    return int(good[j]) if abs(poses.stamps[good[j]] - t) <= period else -1


def dense_map(bag_path: Path, poses: ScanPoses, extrinsics: dict[str, np.ndarray], spin: str, gyro: Any,
              config: DenseConfig, progress: Progress | None = None) -> np.ndarray:  # fmt: skip
    """The dense final map (map frame) of a bag from its localised spinning-lidar scans (`extrinsics`: sensor
    name -> base_link, `gyro`: pipeline.ndt.gyro.GyroRotations in the spinning lidar's frame, or None)."""
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.geometry import invert
    from lidarbench.pipeline.mapping.sources import bag_extrinsics

    progress = progress or silent()
    with open_bag(bag_path) as bag:
        solid = ""
        if config.solid_state and bag.has(config.solid_state, "points"):
            solid = bag.manifest.sensor(config.solid_state).name
        mount = np.eye(4)
        if solid:
            e_solid = extrinsics.get(solid)
            if e_solid is None:
                e_solid = bag_extrinsics(bag.path, bag.manifest, None).matrix(bag.manifest, solid)
            mount = invert(extrinsics[spin]) @ e_solid
        means, _, views = accumulate(bag, spin, solid, poses, mount, gyro, config, progress)
    progress.update("dense map", 1.0, f"carving {len(means)} voxels with {len(views)} scans")
    carved = carve_free_space(means, views, config.carve)
    progress.update("dense map", 1.0, f"denoising {len(carved)} voxels")
    return denoise(carved, config.denoise)
