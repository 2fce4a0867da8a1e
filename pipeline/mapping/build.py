"""Algorithm 1 on a bag: odometry -> still detection -> submaps -> GICP merge -> (OS0 fill) -> denoise,
and the files it writes (map PCD/PLY, submap poses TUM, per-submap fitness CSV/JSON)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.errors import MappingError
from lidarbench.pipeline.mapping.carve import carve_free_space
from lidarbench.pipeline.mapping.config import MapConfig
from lidarbench.pipeline.mapping.denoise import denoise
from lidarbench.pipeline.mapping.fill import fill_from_spinning
from lidarbench.pipeline.mapping.merge import merge_submaps, retry_submaps
from lidarbench.pipeline.mapping.odometry import run_odometry
from lidarbench.pipeline.mapping.result import MapResult, SubmapRecord, summary, summary_json
from lidarbench.pipeline.mapping.sources import bag_extrinsics, read_imu
from lidarbench.pipeline.mapping.still import detect_still
from lidarbench.pipeline.mapping.submaps import integrate_submaps
from lidarbench.pipeline.mapping.timing import StageClock
from lidarbench.pipeline.mapping.write import write_map_outputs
from lidarbench.pipeline.progress import Progress, silent

# share of the whole run per stage, for one progress bar
STAGES = {
    "odometry": (0.0, 0.45),
    "still detection": (0.45, 0.5),
    "submaps": (0.5, 0.65),
    "merge": (0.65, 0.8),
    "fill": (0.8, 0.85),
    "denoise": (0.85, 1.0),
}


def _stage(progress: Progress, name: str) -> Progress:
    start, end = STAGES[name]
    return progress.sub(name, start, end)


@dataclass(frozen=True)
class _BagFrames:
    """A sensor's frames of an open bag by index, each decoded when asked for."""

    bag: Any
    sensor: str

    def __len__(self) -> int:
        return self.bag.count(self.sensor)

    def __getitem__(self, index: int) -> Any:
        return self.bag.frame(self.sensor, index)


def build_map(
    bag_path: str | Path,
    out_dir: str | Path | None = None,
    config: MapConfig | None = None,
    progress: Progress | None = None,
    extrinsics_path: str | Path | None = None,
) -> MapResult:
    """The prior map of a bag (Algorithm 1). Extrinsics: `extrinsics_path`, else the twin's JSON beside
    the bag, else the manifest's published ones. Files are written when `out_dir` is given."""
    from lidarbench.pipeline.bags.reader import open_bag

    config = config or MapConfig()
    progress = progress or silent()
    bag_path = Path(bag_path)
    clock = StageClock()
    with open_bag(bag_path) as bag:
        manifest = bag.manifest
        extrinsics = bag_extrinsics(bag_path, manifest, extrinsics_path)
        spin = manifest.sensor(config.spinning).name
        solid = manifest.sensor(config.solid_state).name
        e_spin, e_solid = extrinsics.matrix(manifest, spin), extrinsics.matrix(manifest, solid)
        for sensor, role in ((spin, "points"), (solid, "points"), (config.imu, "imu")):
            if not bag.has(sensor, role):
                raise MappingError(f"{bag_path}: no {role} stream of {sensor}, which the prior map needs")

        clock.start()
        odometry = run_odometry(
            bag.frames([spin]), e_spin, config.odometry, _stage(progress, "odometry"), total=bag.count(spin)
        )
        clock.stop("odometry")

        clock.start()
        still_progress = _stage(progress, "still detection")
        still_progress.update("still detection", 0.0, "reading IMU")
        imu = read_imu(bag, config.imu)
        periods = detect_still(imu, odometry, config.still)
        still_progress.update("still detection", 1.0, f"{len(periods)} still periods")
        clock.stop("still detection")
        if not periods:
            raise MappingError(f"{bag_path}: no still period found (thresholds: {config.still})")

        clock.start()
        frames = bag.frames([solid], start=periods[0].start - 0.5, stop=periods[-1].stop + 0.5)
        submaps = integrate_submaps(frames, periods, odometry, e_solid, config.submap, _stage(progress, "submaps"))
        clock.stop("submaps")

        clock.start()
        merged = merge_submaps(submaps, config.merge, _stage(progress, "merge"))
        clock.stop("merge")

        points, used = merged.points, 0
        if config.fill.enabled:
            clock.start()
            mids = np.array([0.5 * (s.period.start + s.period.stop) for s in submaps])
            filled, used, views = fill_from_spinning(
                _BagFrames(bag, spin), odometry, e_spin, merged, mids, config.fill, config.merge,
                _stage(progress, "fill"),
            )
            extra = filled[len(merged.points) :]
            merged = retry_submaps(submaps, merged, extra, config.merge)
            # every point, Avia submaps too: a person walking past a still platform is in its Avia submap
            points = carve_free_space(np.concatenate([merged.points, extra]), views, config.fill.carve)
            clock.stop("fill")

    clock.start()
    points = denoise(points, config.denoise, _stage(progress, "denoise"))
    clock.stop("denoise")

    records = [
        SubmapRecord(
            i,
            s.period.start,
            s.period.stop,
            s.frames,
            s.raw_points,
            len(s.points),
            s.rough_pose,
            p.pose,
            p.fitness,
            p.inlier_rmse,
            p.iterations,
            p.converged,
            not p.merged,
            p.moved_m,
            p.reach_m,
        )
        for i, (s, p) in enumerate(zip(submaps, merged.placements, strict=True))
    ]
    result = MapResult(points, odometry, periods, records, {spin: e_spin, solid: e_solid}, used, clock.wall,
                       cpu_timings=clock.cpu)
    if out_dir is not None:
        result.files = write_map_outputs(result, Path(out_dir), config, bag_path)
    return result


__all__ = ["MapResult", "SubmapRecord", "build_map", "summary", "summary_json"]
