"""Overlay data (Fig. 2 of the paper): every lidar's cloud at one moment, in base_link, per sensor."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.bags.reader import TiersBag
from lidarbench.pipeline.calibration.config import LIVOX, CalibrationConfig
from lidarbench.pipeline.calibration.moments import gather

# One colour per sensor (RGB 0-255), shared by the viewer and plots.
SENSOR_COLOURS: dict[str, tuple[int, int, int]] = {
    "OS0-128": (230, 80, 60), "OS1-64": (60, 160, 230), "VLP-16": (240, 200, 40),
    "Avia": (90, 200, 110), "Horizon": (190, 100, 220), "L515": (200, 200, 200),
}


@dataclass(frozen=True)
class OverlayCloud:
    sensor: str
    points: np.ndarray  # (N, 3) float32 in base_link
    colour: tuple[int, int, int]


def overlay(
    bag: TiersBag, stamp: float, extrinsics: Mapping[str, np.ndarray], sensors: list[str] | None = None,
    max_points: int = 200_000, livox_frames: int = CalibrationConfig.livox_frames,
) -> list[OverlayCloud]:
    """Each lidar's cloud nearest `stamp` (Livox: `livox_frames` integrated) mapped by `extrinsics` (keyed by
    sensor key, as pipeline.calibration.extrinsics reads them); clouds are labelled by sensor name."""
    manifest = bag.manifest
    keys = [manifest.sensor(s).key for s in (sensors or list(extrinsics))]
    names = {k: manifest.sensor(k).name for k in keys if k in extrinsics and bag.has(k, "points")}
    config = CalibrationConfig(livox_frames=livox_frames, max_range_m=1e9, min_range_m=0.0)
    moment = gather(bag, stamp, list(names.values()), config)
    rng = np.random.default_rng(0)
    out = []
    for key, name in names.items():
        points = moment.clouds[name]
        if len(points) > max_points:
            points = points[rng.choice(len(points), max_points, replace=False)]
        m = extrinsics[key]
        base = (points @ m[:3, :3].T + m[:3, 3]).astype(np.float32)
        out.append(OverlayCloud(name, base, SENSOR_COLOURS.get(name, (255, 255, 255))))
    return out


def is_livox(sensor: str) -> bool:
    return sensor in LIVOX
