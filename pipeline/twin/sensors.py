"""Sensor models of the TIERS platform: Table I figures from the manifest plus the driver details
the table leaves out (minimum range, range noise, IMU rates), and their mounting on base_link."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from lidarbench.pipeline.manifest import Manifest
from lidarbench.pipeline.twin.config import ExtrinsicsKind, NoiseConfig, SimConfig
from lidarbench.pipeline.twin.patterns import AVIA_PATTERN, HORIZON_PATTERN, FrameRays, ouster_rays, velodyne_rays
from scipy.spatial.transform import Rotation

LidarKind = Literal["ouster", "velodyne", "livox"]
KIND: dict[str, LidarKind] = {"OS0": "ouster", "OS1": "ouster", "Velo": "velodyne", "Avia": "livox", "Hori": "livox"}
MIN_RANGE_M = {"OS0": 0.3, "OS1": 0.3, "Velo": 0.5, "Avia": 1.0, "Hori": 0.5}
IMU_RATE_HZ = {"OS0": 100.0, "OS1": 100.0, "Avia": 200.0, "Hori": 200.0}
# Reference reflectance at which Table I quotes the maximum range (the datasheets use 80 %).
RANGE_REFLECTANCE = 0.8


@dataclass(frozen=True)
class Mount:
    """Where a sensor sits: `matrix` maps sensor-frame points into base_link (p_base = R p + t)."""

    key: str
    name: str
    frame_id: str
    matrix: np.ndarray
    source: str

    def as_json(self, manifest: Manifest | None = None) -> dict[str, object]:
        """This mount as an extrinsics entry (pipeline.calibration.extrinsics spells it)."""
        from lidarbench.pipeline.calibration.extrinsics import extrinsic_entry
        from lidarbench.pipeline.manifest import load_manifest

        sensor = (manifest or load_manifest()).sensor(self.key)
        return extrinsic_entry(sensor, self.matrix, self.frame_id, source=self.source)


@dataclass(frozen=True)
class LidarSpec:
    key: str
    name: str
    kind: LidarKind
    rate_hz: float
    min_range_m: float
    max_range_m: float
    sigma_m: float
    channels: int | None
    fov_v_deg: float | None

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def rays(self, sensor_time: float, columns: int) -> FrameRays:
        """The frame starting at `sensor_time` (s since the sensor started); spinning patterns repeat."""
        if self.kind == "ouster":
            return ouster_rays(int(self.channels or 0), float(self.fov_v_deg or 0), columns, self.rate_hz)
        if self.kind == "velodyne":
            return velodyne_rays(self.rate_hz)
        pattern = AVIA_PATTERN if self.key == "Avia" else HORIZON_PATTERN
        return pattern.rays(sensor_time, self.period_s)


def lidar_spec(manifest: Manifest, key: str, noise: NoiseConfig) -> LidarSpec:
    s = manifest.sensor(key)
    return LidarSpec(
        key=s.key,
        name=s.name,
        kind=KIND[s.key],
        rate_hz=s.rate_hz,
        min_range_m=MIN_RANGE_M[s.key],
        max_range_m=float(s.range_m or 100.0),
        sigma_m=noise.range_sigma_m.get(s.key, 0.02),
        channels=s.channels,
        fov_v_deg=s.fov_v_deg,
    )


def mounts(manifest: Manifest, config: SimConfig, rng_for: Callable[[str], np.random.Generator]) -> dict[str, Mount]:
    """The extrinsics used for the run: published (calibration tool), nominal (hand-measured URDF), or
    published with a seeded perturbation (to test calibration methods against known errors)."""
    kind: ExtrinsicsKind = config.extrinsics
    source_kind = "nominal" if kind == "nominal" else "published"
    out = {}
    for key in config.sensors:
        e = manifest.extrinsic(key, source_kind)
        m = e.matrix()
        source = e.source
        if kind == "perturbed":
            m = _perturb(m, config.noise, rng_for(key))
            source = f"{e.source}, perturbed by the twin (seeded)"
        out[key] = Mount(key, e.sensor, e.frame_id, m, source)
    return out


def _perturb(m: np.ndarray, noise: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    out = m.copy()
    out[:3, 3] += rng.normal(0, noise.extrinsic_perturb_m, 3)
    out[:3, :3] = (
        Rotation.from_rotvec(rng.normal(0, np.radians(noise.extrinsic_perturb_deg), 3)).as_matrix() @ m[:3, :3]
    )
    return out
