"""Calibrate every chosen lidar of a bag against the OS0 (base_link = OS0 turned 45 degrees)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.calibration.config import REFERENCE, CalibrationConfig
from lidarbench.pipeline.calibration.extrinsics import load_extrinsics, manifest_set
from lidarbench.pipeline.calibration.gicp import joint_gicp
from lidarbench.pipeline.calibration.moments import Moment, gather, still_times
from lidarbench.pipeline.calibration.residuals import residuals
from lidarbench.pipeline.calibration.result import CalibrationResult, SensorCalibration, difference
from lidarbench.pipeline.manifest import Manifest, load_manifest
from lidarbench.pipeline.progress import Progress


def calibrate_bag(
    path: str | Path, config: CalibrationConfig | None = None, progress: Progress | None = None,
    manifest: Manifest | None = None,
) -> tuple[CalibrationResult, list[str]]:
    """Each sensor's extrinsic, its residuals and its difference to the published values; warnings."""
    config = config or CalibrationConfig()
    progress = progress or Progress()
    manifest = manifest or load_manifest()
    published = manifest_set(manifest)
    initial = load_extrinsics(config.initial, manifest).complete(published)
    with open_bag(path, manifest=manifest) as bag:
        wanted = [manifest.sensor(s).name for s in config.sensors]
        sensors = [s for s in wanted if bag.has(s, "points")]
        warnings = [f"{s} is not in {Path(path).name}: skipped" for s in wanted if s not in sensors]
        if not bag.has(REFERENCE, "points"):
            raise ValueError(f"{Path(path).name} has no {REFERENCE} clouds: the OS0 is the calibration reference")
        progress.update("still moments", 0.0)
        times, more = still_times(bag, config)
        warnings += more
        moments = []
        for k, t in enumerate(times):
            moments.append(gather(bag, t, [REFERENCE, *sensors], config))
            progress.update("reading clouds", (k + 1) / len(times) * 0.2)
    result = CalibrationResult(initial=str(config.initial))
    # base_link is defined by the OS0 (its frame turned 45 degrees), so the reference never moves.
    reference_to_base = published.matrix(manifest, REFERENCE)
    targets = [_transform(m.clouds[REFERENCE], reference_to_base) for m in moments]
    for i, sensor in enumerate(sensors):
        progress.update(f"calibrating {sensor}", 0.2 + 0.8 * i / len(sensors))
        frame_id = manifest.extrinsic(sensor).frame_id
        result.sensors.append(
            _calibrate_one(sensor, frame_id, moments, targets, initial.matrix(manifest, sensor),
                           published.matrix(manifest, sensor), config)
        )
    progress.update("done", 1.0)
    return result, warnings


def _calibrate_one(
    sensor: str, frame_id: str, moments: list[Moment], targets: list[np.ndarray],
    initial: np.ndarray, published: np.ndarray, config: CalibrationConfig,
) -> SensorCalibration:
    sources = [m.clouds[sensor] for m in moments]
    estimate = joint_gicp(targets, sources, initial, config.stages, config.threads)
    return SensorCalibration(
        sensor=sensor, frame_id=frame_id, extrinsic=estimate, initial=initial,
        residuals=residuals(targets, sources, estimate), residuals_initial=residuals(targets, sources, initial),
        vs_published=difference(estimate, published), moments=[m.stamp for m in moments],
    )


def _transform(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    return points @ m[:3, :3].T + m[:3, 3]
