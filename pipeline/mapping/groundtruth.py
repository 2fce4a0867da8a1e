"""Ground truth the paper's way: the prior map (Algorithm 1), then NDT localisation of every spinning-lidar
scan against it (optionally then a GICP refinement of each pose on the dense map; groundtruth_ndt.tum
then keeps the NDT-only result); the trajectory is of base_link in the map frame, TUM with the scan stamps."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.config import config_dict, load_config, read_json
from lidarbench.pipeline.geometry import invert
from lidarbench.pipeline.mapping.build import build_map
from lidarbench.pipeline.mapping.config import MapConfig
from lidarbench.pipeline.mapping.densify import DenseConfig, DenseMap
from lidarbench.pipeline.mapping.refine import RefineConfig
from lidarbench.pipeline.mapping.result import GroundTruthResult, MapResult
from lidarbench.pipeline.mapping.timing import StageClock
from lidarbench.pipeline.mapping.write import poses_trajectory, write_dense_map
from lidarbench.pipeline.ndt.config import NdtConfig, NeighborSearch
from lidarbench.pipeline.ndt.gyro import GyroRotations
from lidarbench.pipeline.progress import Progress, silent
from lidarbench.pipeline.trajectory import Trajectory, write_tum


def _ground_truth_ndt() -> NdtConfig:
    # 0.75 m cells: on the twin runs 0.5 m and 1.0 m gave 0.19-0.24 deg rotation RMSE on a short run where 0.75 m
    # gave 0.11; min_fitness 0.3 because the map covers only what the Avia and the OS0 fill saw; RADIUS
    # neighbours, the more accurate search (NdtConfig). Speed (bench/groundtruth_ndt.py, hall/301 15 s realistic
    # twin): the first match on every 4th point and 1 mm translation increments as convergence take 82 ms of CPU a
    # scan against 151 ms at 15.0 mm / 0.184 deg APE against 14.8 mm / 0.170 deg, no poor match either way; a
    # 5e-4 rad rotation tolerance saved nothing more and gave 0.197 deg
    return NdtConfig(resolution=0.75, scan_voxel=0.15, min_fitness=0.3, neighbor_search=NeighborSearch.RADIUS,
                     coarse_stride=4, translation_tolerance=1e-3)


@dataclass
class DeskewConfig:
    """Where the NDT stage's deskew takes each scan's rotation within its sweep from. With `imu` (a sensor key
    or name with an IMU stream; its frame is its lidar's), the gyro: its rate integrated over the sweep, its bias
    the mean rate over the still periods; the velocity still comes from the poses. Empty: constant-velocity
    deskew from the poses alone. The paper's Livox IMU, because the twin's hand-pushed cart sways at 1-3 Hz and
    a rate taken from the poses lags and feeds NDT's errors back (hall/301 realistic, 15 s, the NDT stage on the
    same map: 14.3 mm / 0.169 deg from the poses; 0.79 mm / 0.019 deg with the Avia gyro, 0.69 mm / 0.040 deg
    with the OS0's ICM-20948; 0.63 mm / 0.039 deg deskewed with the exact truth)."""

    imu: str = "Avia"


@dataclass
class GroundTruthConfig:
    map: MapConfig = field(default_factory=MapConfig)
    ndt: NdtConfig = field(default_factory=_ground_truth_ndt)
    refine: RefineConfig = field(default_factory=RefineConfig)
    deskew: DeskewConfig = field(default_factory=DeskewConfig)
    dense: DenseConfig = field(default_factory=DenseConfig)

    def to_dict(self) -> dict[str, Any]:
        return config_dict(self)

    def prior_map_config(self) -> MapConfig:
        """The build-map stage's settings: `map`, lightened as `dense` says when the dense map is the final one."""
        dense = self.dense
        if not dense.enabled:
            return self.map
        fill, denoise, odometry = self.map.fill, self.map.denoise, self.map.odometry
        if dense.prior_fill_stride > 0:
            fill = replace(fill, stride=dense.prior_fill_stride)
        if dense.prior_outlier_neighbors is not None:
            denoise = replace(denoise, nb_neighbors=dense.prior_outlier_neighbors)
        if dense.prior_odometry_stride > 0:
            odometry = replace(odometry, frame_stride=dense.prior_odometry_stride)
        return replace(self.map, fill=fill, denoise=denoise, odometry=odometry)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> GroundTruthConfig:
        return load_config(cls, data, overrides)

    @classmethod
    def load(cls, path: Path, overrides: Mapping[str, Any] | None = None) -> GroundTruthConfig:
        """A JSON file with "map", "ndt", "refine", "deskew" and/or "dense" sections, or a bare MapConfig object."""
        data = read_json(Path(path))
        if isinstance(data, dict) and not set(data) <= {"map", "ndt", "refine", "deskew", "dense"}:
            data = {"map": data}
        return load_config(cls, data, overrides, where=str(path))


def localize_scans(
    bag_path: Path, result: MapResult, config: GroundTruthConfig, progress: Progress
) -> tuple[Trajectory, Any]:
    """NDT of every spinning-lidar scan against the map, from the odometry frame's origin."""
    import warnings

    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.ndt import NdtMap, localize_sequence
    from lidarbench.pipeline.ndt.sources import bag_scans

    warnings.filterwarnings("ignore", message=".*TBB threading layer.*")
    ndt_config = config.ndt
    spin = next(iter(result.extrinsics))
    extrinsic = result.extrinsics[spin]
    progress.update("ndt", 0.0, "building the NDT map")
    ndt_map = NdtMap.build(result.points, ndt_config)
    initial = result.odometry.poses[0] @ extrinsic
    with open_bag(bag_path) as bag:
        gyro = deskew_gyro(bag, result, config.deskew, progress)
        loc = localize_sequence(ndt_map, bag_scans(bag, spin), initial, ndt_config, progress, total=bag.count(spin),
                                gyro=gyro)  # fmt: skip
    base = loc.poses @ invert(extrinsic)
    return poses_trajectory(loc.stamps, base, "ndt"), loc


def deskew_gyro(bag: Any, result: MapResult, config: DeskewConfig, progress: Progress) -> GyroRotations | None:
    """The spinning lidar's rotation within its sweeps from `config.imu`'s gyro (None when it is off, or the bag
    has no such stream: then the poses' constant velocity, with a warning)."""
    spin = next(iter(result.extrinsics))
    return gyro_for(bag, result.extrinsics, spin, [(p.start, p.stop) for p in result.periods], config, progress)


def gyro_for(bag: Any, extrinsics: Mapping[str, np.ndarray], spin: str, still: list[tuple[float, float]],
             config: DeskewConfig, progress: Progress) -> GyroRotations | None:  # fmt: skip
    """deskew_gyro from its parts: sensor name -> sensor->base_link, the spinning lidar, the still periods."""
    from lidarbench.pipeline.bags.imu import ImuError
    from lidarbench.pipeline.mapping.sources import bag_extrinsics, read_imu

    if not config.imu:
        return None
    try:
        imu = read_imu(bag, config.imu)
    except ImuError as exc:
        progress.update("ndt", 0.0, f"warning: {exc}; the NDT deskew takes the rotation from the poses")
        return None
    manifest = bag.manifest
    name = manifest.sensor(config.imu).name
    imu_lidar = extrinsics.get(name)  # the map's extrinsics when it used that lidar
    if imu_lidar is None:
        imu_lidar = bag_extrinsics(bag.path, manifest, None).matrix(manifest, name)
    to_spin = invert(extrinsics[spin]) @ imu_lidar
    return GyroRotations.from_imu(imu.stamps, imu.angular_velocity, to_spin[:3, :3], still)


def refine_scans(bag_path: Path, result: MapResult, loc: Any, config: RefineConfig,
                 progress: Progress) -> tuple[Trajectory, np.ndarray]:  # fmt: skip
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.mapping.refine import refine_poses
    from lidarbench.pipeline.ndt.sources import bag_scans

    spin = next(iter(result.extrinsics))
    extrinsic = result.extrinsics[spin]
    with open_bag(bag_path) as bag:
        poses, accepted = refine_poses(result.points, bag_scans(bag, spin), loc.stamps, loc.poses, loc.poor,
                                       config, progress)  # fmt: skip
    return poses_trajectory(loc.stamps, poses @ invert(extrinsic), "ndt+gicp"), accepted


def densify_scans(bag_path: Path, result: MapResult, trajectory: Trajectory, loc: Any, config: GroundTruthConfig,
                  progress: Progress, clock: StageClock | None = None) -> DenseMap:  # fmt: skip
    """The dense final map (pipeline.mapping.densify) from the localised scans: the ground truth's base_link
    poses carried to the spinning lidar, the scans NDT flagged poor left out, deskewed by `config.deskew`'s gyro,
    kept near the prior map."""
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.geometry import pose_matrices
    from lidarbench.pipeline.mapping.densify import ScanPoses, dense_map

    spin = next(iter(result.extrinsics))
    base = np.asarray(pose_matrices(trajectory.positions, trajectory.quaternions)).reshape(-1, 4, 4)
    poses = ScanPoses(trajectory.stamps, base @ result.extrinsics[spin], ~np.asarray(loc.poor, dtype=bool))
    with open_bag(bag_path) as bag:
        gyro = deskew_gyro(bag, result, config.deskew, progress)
    return dense_map(bag_path, poses, result.extrinsics, spin, gyro, config.dense, progress, clock, result.points)


# The NDT stage: (bag, prior map, config, progress) -> (base_link trajectory, LocalizationResult). One piece here
# (localize_scans); chunks of scans across a Dask cluster in lidarbench.pipeline.benchmark.groundtruth.
Localizer = Callable[[Path, MapResult, "GroundTruthConfig", Progress], tuple[Trajectory, Any]]


def generate_ground_truth(
    bag_path: str | Path,
    out_dir: str | Path,
    config: GroundTruthConfig | None = None,
    progress: Progress | None = None,
    localize: Localizer | None = None,
) -> GroundTruthResult:
    """build-map then localize (`localize`, default localize_scans), then (config.dense) the dense final map from
    every localised scan; writes map files, groundtruth.tum, ndt_fitness.csv, map_dense.pcd and the report."""
    from lidarbench.pipeline.mapping.report import write_report

    config = config or GroundTruthConfig()
    progress = progress or silent()
    bag_path, out_dir = Path(bag_path), Path(out_dir)
    clock = StageClock()
    clock.start()
    result = build_map(bag_path, out_dir / "map", config.prior_map_config(), progress.sub("build-map", 0.0, 0.6))
    clock.stop("build-map")
    clock.start()
    trajectory, loc = (localize or localize_scans)(bag_path, result, config, progress.sub("ndt", 0.6, 0.8))
    clock.stop("ndt")
    files = {"groundtruth_tum": out_dir / "groundtruth.tum", "ndt_fitness_csv": out_dir / "ndt_fitness.csv"}
    ndt_trajectory, refined = None, None
    if config.refine.enabled:
        clock.start()
        ndt_trajectory = trajectory
        trajectory, refined = refine_scans(bag_path, result, loc, config.refine, progress.sub("refine", 0.8, 0.88))
        clock.stop("refine")
        files["ndt_tum"] = out_dir / "groundtruth_ndt.tum"
        write_tum(files["ndt_tum"], ndt_trajectory)
    write_tum(files["groundtruth_tum"], trajectory)
    loc.write_fitness_csv(files["ndt_fitness_csv"])
    dense = None
    if config.dense.enabled:
        parts = StageClock()
        clock.start()
        dense = densify_scans(bag_path, result, trajectory, loc, config, progress.sub("dense map", 0.88, 0.95), parts)
        files["map_dense_pcd"] = write_dense_map(out_dir, dense.points)
        clock.stop("dense map")
        clock.wall.update(parts.wall)
        clock.cpu.update(parts.cpu)
    gt = GroundTruthResult(result, trajectory, loc, clock.wall, files, ndt_trajectory, refined, clock.cpu,
                           None if dense is None else dense.points, {} if dense is None else dense.notes())
    progress.update("report", 0.95, "report")
    files.update(write_report(bag_path, gt, out_dir))
    progress.update("report", 1.0, "done")
    return gt
