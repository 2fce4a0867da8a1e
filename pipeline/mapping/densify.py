"""The ground truth's dense final map: every spinning-lidar scan at its localised (NDT) pose, and the solid-state
lidar's frames at the pose of the spinning lidar at each point's time, each deskewed by the gyro, accumulated as
voxel means, then free-space carving (people walking past go) and the denoise surface projection (which averages
the 2 cm range noise of many scans to a few mm).

The prior map (Algorithm 1: Avia still submaps and an OS0 fill from keyframes) only has to be good enough for NDT to
lock on to; once every scan has a mm-accurate pose, the whole recording is the map. On hall/303 (15 s realistic
twin) the prior map held 53 % of the true surface the lidars hit: its OS0 fill registers every 5th frame and adds
only what is 10 cm or more from the Avia map (bench/completeness_diagnosis.py)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.mapping.carve import RangeImage, carve_free_space
from lidarbench.pipeline.mapping.clock import ClockConfig, ClockOffset, estimate_offset, fixed_offset
from lidarbench.pipeline.mapping.config import CarveConfig, DenoiseConfig, SeeThroughConfig
from lidarbench.pipeline.mapping.denoise import denoise
from lidarbench.pipeline.mapping.seethrough import seen_through
from lidarbench.pipeline.mapping.timing import StageClock
from lidarbench.pipeline.progress import Progress, silent
from scipy.spatial.transform import Rotation


@dataclass
class DenseConfig:
    """Which scans make the dense map and how they are cleaned."""

    # on by default (`lidarbench groundtruth --no-dense` keeps the prior map as the final map): the prior map held
    # 0.44-0.89 of the observed true surface on the held-out realistic twins (5 scenes x seeds 311-313, 15 s); the
    # figures of the shipped settings are in the README
    enabled: bool = True
    # the solid-state lidar's frames too, moving ones included, at the spinning lidar's pose at each point's time
    # ('' for the spinning lidar alone)
    solid_state: str = "Avia"
    min_range: float = 0.5  # m, nearer returns are the platform and its operator
    max_range: float = 100.0
    # every n-th localised spinning-lidar scan goes into the map: 2 saved a quarter of the stage and cost a tenth
    # of the completeness (hall/305 0.979 -> 0.878, road/306 0.898 -> 0.804), the far surfaces' voxels falling
    # under the sparse-cell and plane-fit counts
    spin_every: int = 1
    # the prior map then only has to be good enough for NDT to lock on to, support the dense map's cells and fit
    # its clock offset: every prior_fill_stride-th OS0 frame fills it (0: the map config's own). Seeds 305-306
    # (15 s realistic), build-map then trajectory RMSE, every 5th against every 10th: hall 28.9 -> 16.3 s, 1.36 ->
    # 1.37 mm; corridor 16.1 -> 7.7 s, 3.07 -> 2.86 mm; road 28.0 -> 17.3 s, 0.91 -> 0.78 mm (those without the
    # k-NN outlier test too). prior_outlier_neighbors replaces the map's k-NN outlier test (None: its own; 0: none)
    # and must keep it: the strays it removes are ghosts that would support the dense map's (road/306, support
    # cells 2 m: 12.5 mm map mean without it, 3.1 with)
    prior_fill_stride: int = 10
    prior_outlier_neighbors: int | None = None
    # the prior map's odometry registers every n-th spinning-lidar frame (0: the map config's own). Every 2nd on the
    # dev twins (hall/road/corridor/forest 305, 15 s): odometry 7.8/10.0/4.3/12.2 s -> 4.6/5.7/2.1/4.9, trajectory
    # 1.41/1.39/2.99/1.72 mm -> 1.38/1.43/2.47/1.73, completeness within 0.002 (corridor 0.874 -> 0.895)
    prior_odometry_stride: int = 2
    # m, edge of the running-mean accumulator: 2 cm, not the map's 1 cm, because the 2 cm range noise spreads a
    # surface's returns over a shell of ~8 cm and most 1 cm voxels of it held one return (hall/303: 12 M voxels,
    # 52 s of CPU for the whole stage); the surface projection puts the 2 cm means back on the surface
    voxel: float = 0.02
    # s: points are carried to the map with the pose at their time rounded to this (an OS0 column is 98 us at
    # 1024x10; 25 us at 1 m/s is 0.03 mm)
    time_bin_s: float = 5e-5
    # every n-th spinning-lidar scan's range image votes in the free-space carving (1 s apart at 10 Hz: a walking
    # person is metres on; the cost grows with views x map cells)
    carve_every: int = 15
    # the nearest return in the 3x3 bins around a cell's direction decides "seen through": a corridor's walls seen
    # at a grazing angle were carved by the farther return of their own bin (corridor/305, 10-20 m from the path:
    # completeness 0.64 with the bin alone, 0.84 without carving; no support cells: 0.912 overall at 4.6 mm with
    # reach 1, 5.6 mm with reach 2)
    carve: CarveConfig = field(default_factory=lambda: CarveConfig(reach_bins=1))
    # voxels whose latest observer saw them through a planar patch of the map (mirror ghosts behind the road's
    # glass facades: 0.5 % of road/372's 25 s map, 1-7 m behind the true surface, 80-90 % of its 24.5 mm mean)
    see_through: SeeThroughConfig = field(default_factory=SeeThroughConfig)
    # voxels in a sparse_cell_m cell with fewer than sparse_min_voxels voxels are dropped: mirror ghosts behind
    # glass and strays (hall/303: 0.09 % of the points, 2-20 m off the surface, made 9 of a 11.7 mm map mean); a
    # statistical k-NN outlier test of the ~6 M points did the same at 30 s and also dropped the far sparse surface
    sparse_cell_m: float = 0.2
    sparse_min_voxels: int = 6
    # ... tapering linearly to sparse_far_min_voxels between sparse_taper_from_m and sparse_taper_to_m from the
    # path (a surface's returns per cell fall with the square of its range), and a voxel kept only thanks to the
    # taper must pass the line-of-sight test below even near the prior map (the road's far facade ghosts sit
    # within its cells). Dev twins (15 s realistic), completeness / map mean, 6 everywhere -> 3 from 20 to 40 m ->
    # this, all with the line-of-sight test: road/306 0.907 / 3.3 mm -> 0.913 / 3.6 -> 0.919 / 3.8, road/307
    # 0.896 / 4.0 -> 0.904 / 4.2 -> 0.913 / 5.0, forest/306 0.910 -> 0.912, corridor/305 0.915 -> 0.916,
    # corridor/306 0.904 -> 0.906, hall/306 0.971 -> 0.972 (map means within 0.1 mm); without that test on the
    # taper's voxels road/307 was 5.7 mm at 3 from 20 m; 1 from 20 m: road/307 7.0 mm
    sparse_far_min_voxels: int = 2
    sparse_taper_from_m: float = 10.0
    sparse_taper_to_m: float = 30.0
    # kept only within the 3x3x3 block of support_cell_m cells around a prior-map point (0: no such test): the
    # prior map's consensus and outlier tests have kept out what is not static structure, which the dense map's
    # carving misses where no later scan saw through it (mirror ghosts behind the road's glass facades, returns
    # through glass from outside a room). 2 m, because the prior map lacks most far surfaces (a corridor's walls
    # 10-20 m on) while the ghosts that matter are metres from anything real. Realistic 15 s twins (seeds
    # 305-307, the prior map of every 5th frame), map mean / completeness without, then 0.25 / 1 / 2 m (carving
    # reach 1): road/306 13.3 mm / 0.905, 2.3 / 0.858, 3.1 / 0.895, 3.9 / 0.898; road/307 5.0 / 0.894, 2.9 /
    # 0.823, 3.2 / 0.869, 3.5 / 0.879;
    # corridor/305 4.6 / 0.912, - / 0.811, 4.6 / 0.884, 4.7 / 0.900; hall/305 1.95 / 0.981, 1 m: 2.0 / 0.972
    support_cell_m: float = 2.0
    # ... or when the straight line to it from the nearest point of the path meets no other dense-map voxel (cells
    # of support_sight_cell_m; its last support_sight_slack share + support_sight_margin_m is not tested, where a
    # surface seen at a slant shares the line's cells): the prior map lacks far surfaces seen in plain view (a
    # corridor's walls 20-40 m on, where it held nothing), while a ghost lies behind the pane or facade that
    # mirrored it. Dev twins (15 s realistic), completeness / map mean without -> with: corridor/305 0.895 / 4.9
    # mm -> 0.914 / 4.9, corridor/306 0.895 / 5.6 -> 0.904 / 5.6, road/306 0.900 / 3.2 -> 0.907 / 3.3, road/307
    # 0.880 / 3.9 -> 0.896 / 4.0 (of the road/306 voxels it tested, 10447 were ghosts, 0.2 m or more off the
    # true surface: it kept 42); the prior map as the occluder instead kept 6685 (map mean 12 mm): it lacks most
    # panes. 0.05 m cells: 219 kept, 0.2 m: fewer far walls (corridor/305 0.911). 0: no such exemption
    support_sight_cell_m: float = 0.1
    support_sight_slack: float = 0.1
    support_sight_margin_m: float = 0.5
    # a return of an organised scan is left out when at least ghost_nearer_share of the returns within ghost_reach
    # columns on its own beam row are nearer by more than ghost_margin_m + ghost_margin_per_m * its range: mirror
    # ghosts behind glass appear behind the wall the pane is mounted on, or outside a window, where no beam looks,
    # so the carving cannot remove them (corridor/304: 1.5 % of the map, 0.5-2 m behind the walls, 71 % of a 17.1
    # mm map mean; indoor_lab/311: 0.25 %, 9-13 m outside its windows, 89 % of a 27.1 mm mean). Share rules on
    # corridor/304: every neighbour nearer, 2 columns: 10.0 mm; all but 3 of at least 5 of 8: 5.5 mm (no help
    # at a window, where through-beams return nothing and a ghost has 2 neighbours); 0 columns: no test
    ghost_reach: int = 4
    ghost_nearer_share: float = 0.6
    # ... unless at least ghost_keep_similar of the 6 returns on the beams above and below it (its azimuth +-1
    # column) are within that margin of its range (0: no exemption): a trunk seen between nearer trunks goes on
    # along the beams above and below, a mirror ghost is alone among pane returns, drop-outs and other ghosts.
    # Without it the test threw away far forest (forest/305: the voxel means before any clean-up held 0.867 of the
    # observed surface, 0.972 with no ghost test, 0.944 with this). Realistic 15 s twins, completeness / map mean,
    # without -> with: forest/305 0.854 -> 0.928, forest/306 0.847 -> 0.912, hall/305 0.967 -> 0.970, road/306
    # 0.898 / 3.1 mm -> 0.900 / 3.2 mm, road/307 0.877 / 3.5 -> 0.881 / 4.0, corridor/305 0.873 / 4.6 -> 0.874 /
    # 5.4, indoor_lab/305 0.987 / 4.3 both; 3 similar: forest/305 0.891. Those were the 8 around it, its own row's
    # two too, which kept ghosts that come in twos and threes along a beam: the 6 instead, forest/305 0.927 ->
    # 0.924, corridor/305 5.43 -> 4.88 mm, corridor/306 6.45 -> 5.63 mm, road/306 3.22 -> 3.18 mm (both beams
    # needed: forest 0.918; the same azimuth only: forest 0.909, corridor 4.6 / 4.9 mm)
    ghost_keep_similar: int = 2
    # the solid-state lidar's frames (no beam rows) against the spinning lidar's latest scan, in the (2 reach + 1)^2
    # bins of its range image around each return: indoor_lab/311's Avia ghosts outside its windows were 26.5 of a
    # 27 mm map mean (3.1 mm with the test). It costs completeness where grazing floor and walls share bins with far
    # surfaces (corridor/304 0.904 -> 0.867, road/304 0.896 -> 0.879, hall/304 0.970 -> 0.966), and dropping the
    # Avia costs more (corridor 0.79); keeping Avia voxels only near OS0 ones (0.5 m) kept the window ghosts
    ghost_view_reach: int = 2  # both ghost tests are off with ghost_reach 0
    # every n-th spinning-lidar scan is the view the solid-state frames are tested against until the next one:
    # its range image is 8-16 ms of CPU a scan, and 0.1 s more of platform motion only moves the view's origin
    ghost_view_every: int = 2
    ghost_margin_m: float = 0.3
    ghost_margin_per_m: float = 0.03
    # s added to the solid-state lidar's stamps to put them on the spinning lidar's clock; None: estimated from the
    # moving frames against the prior map (pipeline.mapping.clock)
    solid_clock_offset_s: float | None = None
    clock: ClockConfig = field(default_factory=ClockConfig)
    # no k-NN outlier test and no 1 cm re-voxelisation of the projected 2 cm means: the sparse and support cells
    # drop the strays, and the 1 cm voxel mean merged next to nothing (hall/304: 3.39 -> 3.17 mm, completeness
    # 0.9666 -> 0.9667, 4 s less)
    denoise: DenoiseConfig = field(default_factory=lambda: DenoiseConfig(nb_neighbors=0, voxel=0.0))


@dataclass(frozen=True)
class ScanPoses:
    """Localised spinning-lidar scans: stamps (N,), sensor -> map poses (N, 4, 4), and which ones to use."""

    stamps: np.ndarray
    poses: np.ndarray
    usable: np.ndarray

    def _neighbours(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per scan the indices of the scans before and after it (itself at the ends) and the time between them."""
        n = len(self.stamps)
        lo, hi = np.clip(np.arange(n) - 1, 0, n - 1), np.clip(np.arange(n) + 1, 0, n - 1)
        return lo, hi, np.maximum(self.stamps[hi] - self.stamps[lo], 1e-6)

    def velocities(self) -> np.ndarray:
        """(N, 3) velocity of each scan's sensor in its own frame, by central differences of the positions."""
        if len(self.stamps) < 2:
            return np.zeros((len(self.stamps), 3))
        lo, hi, dt = self._neighbours()
        world = (self.poses[hi, :3, 3] - self.poses[lo, :3, 3]) / dt[:, None]
        return np.einsum("nji,nj->ni", self.poses[:, :3, :3], world)

    def angular_speeds(self) -> np.ndarray:
        """(N,) rad/s of each scan, from the rotation between its neighbouring scans."""
        if len(self.stamps) < 2:
            return np.zeros(len(self.stamps))
        lo, hi, dt = self._neighbours()
        rel = np.einsum("nji,njk->nik", self.poses[lo, :3, :3], self.poses[hi, :3, :3])
        return np.linalg.norm(Rotation.from_matrix(rel).as_rotvec(), axis=1) / dt


def _frame_points(frame: Any, config: DenseConfig) -> tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
    """(x, y, z) of a cloud, which returns to use (finite, not an organised cloud's zero, within range) and per
    point its time bin (config.time_bin_s after the earliest time) and the bins' offsets from the stamp."""
    p = frame.points
    x, y, z = p["x"], p["y"], p["z"]
    r2 = x * x + y * y + z * z
    valid = np.isfinite(r2) & (r2 >= config.min_range**2) & (r2 <= config.max_range**2)
    times = p["time"].astype(np.float64) if "time" in (p.dtype.names or ()) else np.zeros(len(p))
    if not valid.any():
        return (x, y, z), valid, np.zeros(len(p), dtype=np.int64), np.zeros(1)
    if config.ghost_reach > 0 and frame.height > 1 and frame.height * frame.width == len(p):
        from lidarbench.pipeline.mapping.kernels import behind_neighbours

        valid &= ~behind_neighbours(np.ascontiguousarray(r2, dtype=np.float64).ravel(), valid.ravel(), frame.height,
                                    frame.width, config.ghost_reach, config.ghost_margin_m, config.ghost_margin_per_m,
                                    config.ghost_nearer_share,
                                    config.ghost_keep_similar).reshape(valid.shape)  # fmt: skip
    first = float(times[valid].min())
    bins = np.clip(np.rint((times - first) / config.time_bin_s), 0, None).astype(np.int64)
    bins[~valid] = 0
    return (x, y, z), valid, bins, first + config.time_bin_s * np.arange(int(bins.max()) + 1)


def _column_transforms(rotvecs: np.ndarray, offsets: np.ndarray, velocity: np.ndarray,
                       pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Per time bin: rotation (K, 3, 3) and translation (K, 3) from the sensor at that time to the map, for its
    rotation since `pose`'s stamp (`rotvecs`), its velocity in its own frame and the times since the stamp."""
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


def _bin_transforms(offsets: np.ndarray, stamp: float, poses: ScanPoses, i: int, velocity: np.ndarray, gyro: Any,
                    mount: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Rotation (K, 3, 3) and translation (K, 3) to the map of a sensor measuring at `stamp + offsets`, for the
    spinning lidar's scan i; `mount` (4x4, this sensor -> the spinning lidar) for another lidar on the platform."""
    since = stamp + offsets - poses.stamps[i]
    rot, trans = _column_transforms(_motion_rotvecs(gyro, poses.stamps[i], since, poses, i), since, velocity,
                                    poses.poses[i])  # fmt: skip
    if mount is not None:
        trans = trans + rot @ mount[:3, 3]
        rot = rot @ mount[:3, :3]
    return rot, trans


@dataclass(frozen=True)
class Accumulated:
    """Voxel means (M, 3), their counts and where the latest frame that added to each was taken (M, 3), the
    carving's range images and the solid-state clock offset used."""

    means: np.ndarray
    counts: np.ndarray
    observers: np.ndarray
    views: list[RangeImage]
    clock: ClockOffset | None


@dataclass(frozen=True)
class DenseMap:
    """The dense final map (map frame) and the solid-state lidar's clock offset it used (None: no such lidar)."""

    points: np.ndarray
    solid_clock: ClockOffset | None = None

    def notes(self) -> dict[str, Any]:
        """Plain data for the report."""
        return {"solid_state_clock": None if self.solid_clock is None else self.solid_clock.to_dict()}


@dataclass(frozen=True)
class _Held:
    """A solid-state frame's usable returns (sensor frame), their time bins and the bins' offsets from its stamp:
    placed once the clock offset is known."""

    xyz: tuple[np.ndarray, ...]
    bins: np.ndarray
    offsets: np.ndarray
    stamp: float


def accumulate(bag: Any, spin: str, solid: str, poses: ScanPoses, mount: np.ndarray, gyro: Any, config: DenseConfig,
               progress: Progress, reference: np.ndarray | None = None) -> Accumulated:  # fmt: skip
    """The voxel means of every localised scan of `spin` and, when `solid`, every frame of it (`mount`: solid ->
    spin), its clock offset estimated against `reference` (the prior map) unless config gives one."""
    from lidarbench.pipeline.mapping.voxel_hash import VoxelHash

    velocities = poses.velocities()
    views: list[RangeImage] = []
    sensors = [spin] + ([solid] if solid else [])
    table = VoxelHash(config.voxel)
    last: RangeImage | None = None  # the latest spinning-lidar scan, the solid-state frames' ghost test
    held: list[_Held] = []
    origins: list[np.ndarray] = []  # per frame added, the sensor's position in the map mid-frame
    total = sum(bag.count(s) for s in sensors)
    for done, frame in enumerate(bag.frames(sensors)):
        progress.update("dense map", done / max(total, 1), f"{frame.sensor} frame {done + 1}/{total}")
        stamp = float(frame.stamp)
        if frame.sensor == spin:
            i = _scan_index(poses, stamp)
            if i < 0:
                continue  # a scan NDT did not localise (flagged poor) adds nothing
            add = i % max(config.spin_every, 1) == 0
            carve = config.carve.enabled and i % max(config.carve_every, 1) == 0
            view = carve or (solid and config.ghost_reach > 0 and i % max(config.ghost_view_every, 1) == 0)
            if not (add or view):
                continue
            xyz, valid, bins, offsets = _frame_points(frame, config)
            if not valid.any():
                continue
            rot, trans = _bin_transforms(offsets, stamp, poses, i, velocities[i], gyro)
            if view:
                last = _range_image(xyz, valid, bins, rot, trans, poses.poses[i], config.carve)
            if carve:
                views.append(last)  # type: ignore[arg-type]
            if add:
                table.add(xyz, valid, bins, rot, trans, observer=len(origins))
                origins.append(trans[len(trans) // 2])
            continue
        xyz, valid, bins, offsets = _frame_points(frame, config)
        if not valid.any():
            continue
        i = _nearest_usable(poses, stamp + float(offsets[len(offsets) // 2]))
        if i < 0:
            continue
        if last is not None and config.ghost_reach > 0:  # a few ms of clock offset move nothing by 0.3 m
            rot, trans = _bin_transforms(offsets, stamp, poses, i, velocities[i], gyro, mount)
            valid = valid & ~_behind_view(xyz, valid, bins, rot, trans, last, config)
        held.append(_Held(tuple(c[valid] for c in xyz), bins[valid], offsets, stamp))
    clock = None
    if solid:
        progress.update("dense map", 1.0, f"{solid} clock offset")
        clock = _solid_clock(held, poses, velocities, gyro, mount, reference, config)
        progress.log(f"dense map: {solid} clock offset {1e3 * clock.offset_s:+.2f} ms"
                     + (f" ({clock.note})" if clock.note else ""))  # fmt: skip
        for h in held:
            _add_held(table, h, clock.offset_s, poses, velocities, gyro, mount, origins)
    means, counts = table.means()
    progress.update("dense map", 1.0, f"{len(means)} voxels")
    observers = np.asarray(origins, dtype=np.float64).reshape(-1, 3)[table.observers()]
    return Accumulated(means, counts, observers, views, clock)


def _place_held(h: _Held, offset_s: float, poses: ScanPoses, velocities: np.ndarray, gyro: Any,
                mount: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:  # fmt: skip
    """Rotation and translation per time bin of a held frame with its stamp shifted by `offset_s` (None when no
    usable scan is near it)."""
    stamp = h.stamp + offset_s
    i = _nearest_usable(poses, stamp + float(h.offsets[len(h.offsets) // 2]))
    if i < 0:
        return None
    return _bin_transforms(h.offsets, stamp, poses, i, velocities[i], gyro, mount)


def _add_held(table: Any, h: _Held, offset_s: float, poses: ScanPoses, velocities: np.ndarray, gyro: Any,
              mount: np.ndarray, origins: list[np.ndarray]) -> None:  # fmt: skip
    placed = _place_held(h, offset_s, poses, velocities, gyro, mount)
    if placed is not None:
        rot, trans = placed
        table.add(h.xyz, np.ones(len(h.bins), dtype=bool), h.bins, rot, trans, observer=len(origins))
        origins.append(trans[len(trans) // 2])


def _solid_clock(held: list[_Held], poses: ScanPoses, velocities: np.ndarray, gyro: Any, mount: np.ndarray,
                 reference: np.ndarray | None, config: DenseConfig) -> ClockOffset:  # fmt: skip
    """The configured offset, else the one at which the held frames fit `reference` best."""
    if config.solid_clock_offset_s is not None:
        return fixed_offset(config.solid_clock_offset_s)
    if not config.clock.enabled or reference is None:
        return fixed_offset(0.0)
    rates, speeds = poses.angular_speeds(), np.linalg.norm(velocities, axis=1)
    motion, samples = [], []
    for h in held:
        i = _nearest_usable(poses, h.stamp + float(h.offsets[len(h.offsets) // 2]))
        take = np.linspace(0, len(h.bins) - 1, min(len(h.bins), config.clock.points_per_frame)).astype(np.int64)
        local = np.stack([c[take] for c in h.xyz], axis=1).astype(np.float64)
        # only the sampled points' time bins are placed at each trial offset
        used, inverse = np.unique(h.bins[take], return_inverse=True)
        samples.append((local, _Held(h.xyz, h.bins, h.offsets[used], h.stamp), inverse))
        reach = float(np.median(np.linalg.norm(local, axis=1))) if len(local) else 0.0
        motion.append(0.0 if i < 0 else rates[i] * reach + speeds[i])  # m/s: mm per ms of offset

    def place(k: int, offset_s: float) -> np.ndarray:
        local, frame, inverse = samples[k]
        placed = _place_held(frame, offset_s, poses, velocities, gyro, mount)
        if placed is None:
            return np.empty((0, 3))
        rot, trans = placed
        return np.einsum("nij,nj->ni", rot[inverse], local) + trans[inverse]

    return estimate_offset(motion, place, reference, config.clock)


def _range_image(xyz: tuple[np.ndarray, ...], valid: np.ndarray, bins: np.ndarray, rot: np.ndarray,
                 trans: np.ndarray, pose: np.ndarray, config: CarveConfig) -> RangeImage:  # fmt: skip
    """The deskewed scan's range image (in the sensor frame at its stamp): the carving's and the ghost test's."""
    from lidarbench.pipeline.mapping.kernels import deskewed_range_image

    x, y, z = (np.ascontiguousarray(c).ravel() for c in xyz)
    image, low, step = deskewed_range_image(x, y, z, np.ascontiguousarray(valid).ravel(),
                                            np.ascontiguousarray(bins, dtype=np.int64).ravel(),
                                            np.ascontiguousarray(rot, dtype=np.float64),
                                            np.ascontiguousarray(trans, dtype=np.float64),
                                            np.ascontiguousarray(pose, dtype=np.float64), config.el_bins,
                                            config.az_bins)  # fmt: skip
    return RangeImage(pose[:3, 3].copy(), pose[:3, :3].copy(), image, float(low), float(step))


def _behind_view(xyz: tuple[np.ndarray, ...], valid: np.ndarray, bins: np.ndarray, rot: np.ndarray,
                 trans: np.ndarray, view: RangeImage, config: DenseConfig) -> np.ndarray:  # fmt: skip
    """Per return of a solid-state frame whether it lies behind what the spinning lidar's latest scan (`view`) saw
    around its direction (kernels.behind_image): a non-repetitive pattern has no beam rows of its own to test."""
    from lidarbench.pipeline.mapping.kernels import behind_image

    local = np.stack([c[valid] for c in xyz], axis=1).astype(np.float64)
    b = bins[valid]
    world = np.einsum("nij,nj->ni", rot[b], local) + trans[b]
    behind = np.zeros(len(valid), dtype=bool)
    behind[np.flatnonzero(valid)] = behind_image(
        world, view.origin, view.rotation, view.ranges, view.el_low, view.el_step, config.ghost_view_reach,
        config.ghost_margin_m, config.ghost_margin_per_m, config.ghost_nearer_share)  # fmt: skip
    return behind


def _scan_index(poses: ScanPoses, stamp: float) -> int:
    """The index of the usable scan at exactly `stamp`, -1 when it is not one."""
    i = int(np.searchsorted(poses.stamps, stamp - 1e-6))
    if i >= len(poses.stamps) or abs(poses.stamps[i] - stamp) > 1e-6 or not poses.usable[i]:
        return -1
    return i


def _nearest_usable(poses: ScanPoses, t: float) -> int:
    """The usable scan nearest in time to `t` within one scan period, -1 when there is none."""
    good = np.flatnonzero(poses.usable)
    if not len(good):
        return -1
    j = int(np.argmin(np.abs(poses.stamps[good] - t)))
    period = float(np.median(np.diff(poses.stamps))) if len(poses.stamps) > 1 else 0.1
    return int(good[j]) if abs(poses.stamps[good[j]] - t) <= period else -1


def sparse_minimum(from_path: np.ndarray, config: DenseConfig) -> np.ndarray:
    """Per voxel (its distance from the path, m) the fewest voxels its sparse cell must hold (DenseConfig)."""
    lo, hi = config.sparse_taper_from_m, config.sparse_taper_to_m
    share = np.clip((from_path - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    far = min(config.sparse_far_min_voxels, config.sparse_min_voxels)
    return config.sparse_min_voxels + share * (far - config.sparse_min_voxels)


def keep_cells(means: np.ndarray, path: np.ndarray, support: np.ndarray | None, config: DenseConfig) -> np.ndarray:
    """(M,) bool: the voxel means (map frame) the sparse-cell and support tests of `config` keep, for the path
    (the localised scans' positions, (K, 3)) and the prior map `support` (None: no support test)."""
    from lidarbench.pipeline.mapping.voxel_hash import cell_point_counts, near_cells, sight_blocked
    from scipy.spatial import cKDTree

    if not len(means) or not len(path):
        return np.zeros(len(means), dtype=bool)
    tree = cKDTree(path)
    dense = config.sparse_min_voxels
    counts = cell_point_counts(means, config.sparse_cell_m) if dense > 1 else np.full(len(means), max(dense, 1))
    ok = counts >= dense
    taper = np.flatnonzero(~ok & (counts >= config.sparse_far_min_voxels))  # only these need their range
    if len(taper):
        ok[taper] = counts[taper] >= sparse_minimum(tree.query(means[taper], k=1, workers=-1)[0], config)
    kept = np.flatnonzero(ok)
    points = means[kept]
    trusted = counts[kept] >= dense
    if support is not None and config.support_cell_m > 0:
        trusted &= near_cells(points, support, config.support_cell_m) if len(support) else False
    doubt = np.flatnonzero(~trusted)
    if config.support_sight_cell_m > 0 and len(doubt):
        origins = path[tree.query(points[doubt], k=1, workers=-1)[1]]
        blocked = sight_blocked(points[doubt], origins, points, config.support_sight_cell_m,
                                config.support_sight_slack, config.support_sight_margin_m)  # fmt: skip
        trusted[doubt[~blocked]] = True
    keep = np.zeros(len(means), dtype=bool)
    keep[kept[trusted]] = True
    return keep


def dense_map(bag_path: Path, poses: ScanPoses, extrinsics: dict[str, np.ndarray], spin: str, gyro: Any,
              config: DenseConfig, progress: Progress | None = None, clock: StageClock | None = None,
              support: np.ndarray | None = None) -> DenseMap:  # fmt: skip
    """The dense final map (map frame) of a bag from its localised spinning-lidar scans (`extrinsics`: sensor
    name -> base_link, `gyro`: pipeline.ndt.gyro.GyroRotations in the spinning lidar's frame, or None), near
    `support` (the prior map, config.support_cell_m); `clock` gets the seconds of its parts ("dense
    accumulate", "dense see-through", "dense carve", "dense denoise")."""
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.geometry import invert
    from lidarbench.pipeline.mapping.sources import bag_extrinsics

    progress = progress or silent()
    clock = clock or StageClock()
    clock.start()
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
        acc = accumulate(bag, spin, solid, poses, mount, gyro, config, progress, support)
    keep = keep_cells(acc.means, poses.poses[poses.usable, :3, 3], support, config)
    means, observers, views = acc.means[keep], acc.observers[keep], acc.views
    clock.stop("dense accumulate")
    progress.update("dense map", 1.0, f"testing {len(means)} voxels for returns seen through glass")
    clock.start()
    means = means[~seen_through(means, observers, config.see_through)]
    clock.stop("dense see-through")
    progress.update("dense map", 1.0, f"carving {len(means)} voxels with {len(views)} scans")
    clock.start()
    carved = carve_free_space(means, views, config.carve)
    clock.stop("dense carve")
    progress.update("dense map", 1.0, f"denoising {len(carved)} voxels")
    clock.start()
    points = denoise(carved, config.denoise)
    clock.stop("dense denoise")
    return DenseMap(points, acc.clock)
