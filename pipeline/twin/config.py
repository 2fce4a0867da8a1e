"""Configuration of a digital-twin run: which scene, which sensors, how the platform moves.

Everything that changes the output is in `SimConfig`; the config is written beside the bag
(sim_config.json) so a run can be repeated exactly from it."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

SceneName = Literal["indoor_lab", "corridor", "hall", "forest", "road"]
SCENES: tuple[str, ...] = ("indoor_lab", "corridor", "hall", "forest", "road")
LIDAR_KEYS: tuple[str, ...] = ("OS0", "OS1", "Velo", "Avia", "Hori")
RESOLUTIONS: dict[str, tuple[int, int]] = {"2048x10": (2048, 10), "1024x10": (1024, 10), "512x10": (512, 10)}
ExtrinsicsKind = Literal["published", "nominal", "perturbed"]


@dataclass(frozen=True)
class SceneConfig:
    """A procedural scene. `size_scale` stretches the layout (1.0 = the default footprint)."""

    name: SceneName = "indoor_lab"
    seed: int = 0
    size_scale: float = 1.0
    clutter: float = 1.0  # multiplier on the number of furniture / trunks / undergrowth items

    def __post_init__(self) -> None:
        if not self.size_scale > 0 or not self.clutter >= 0:
            raise ValueError(f"scene size_scale must be > 0 and clutter >= 0, got {self.size_scale}, {self.clutter}")


@dataclass(frozen=True)
class MotionConfig:
    """Pushed-cart motion: cruise speed, stop-and-go pauses, still start."""

    speed_mps: float = 0.8
    initial_still_s: float = 10.0  # as the paper's first 10 s; capped to a quarter of short runs
    stop_every_s: float = 12.0  # mean driving time between stops
    stop_duration_s: tuple[float, float] = (2.0, 5.0)
    ramp_s: float = 1.5  # time to accelerate from still to cruise speed
    base_height_m: float = 1.1  # base_link above the ground
    wobble_deg: float = 0.8  # roll/pitch sway amplitude while moving


@dataclass(frozen=True)
class NoiseConfig:
    """Per-sensor range noise (1 sigma, m) and IMU noise densities; 0 disables a term."""

    range_sigma_m: dict[str, float] = field(
        default_factory=lambda: {"OS0": 0.02, "OS1": 0.015, "Velo": 0.03, "Avia": 0.02, "Hori": 0.02}
    )
    # White noise per sample; ICM-20948 datasheet densities (0.015 deg/s/sqrt(Hz), 230 ug/sqrt(Hz)) at
    # 100 Hz give about these values; the Livox BMI088 is similar.
    gyro_sigma: float = 0.002  # rad/s
    accel_sigma: float = 0.02  # m/s^2
    gyro_bias_sigma: float = 0.003  # rad/s, constant per IMU, drawn once
    accel_bias_sigma: float = 0.05  # m/s^2, constant per IMU, drawn once
    mocap_sigma_m: float = 0.0005
    gnss_sigma_m: tuple[float, float] = (0.015, 0.03)  # RTK horizontal, vertical
    extrinsic_perturb_m: float = 0.01  # used when extrinsics == "perturbed"
    extrinsic_perturb_deg: float = 0.5


@dataclass(frozen=True)
class SimConfig:
    """One twin run. `sensors` are manifest keys; `resolution` applies to the Ouster lidars."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    duration_s: float = 20.0
    seed: int = 0
    sensors: tuple[str, ...] = LIDAR_KEYS
    resolution: str = "2048x10"
    imus: bool = True
    mocap: bool | None = None  # None: on in indoor and forest scenes
    gnss: bool | None = None  # None: on in the road scene
    ouster_images: bool = True
    extrinsics: ExtrinsicsKind = "published"
    release: Literal["enhanced"] = "enhanced"
    fmt: Literal["ros1", "ros2"] = "ros1"
    livox_imu_in_g: bool = True  # the Livox driver publishes accelerations in g, not m/s^2
    motion: MotionConfig = field(default_factory=MotionConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    truth_rate_hz: float = 200.0
    mocap_rate_hz: float = 120.0
    gnss_rate_hz: float = 5.0
    gnss_origin: tuple[float, float, float] = (60.45, 22.28, 10.0)  # lat, lon (deg), alt (m): Turku
    start_time: float = 1_664_000_000.0  # Unix time of simulation time 0 (bag stamps = start_time + t)

    def __post_init__(self) -> None:
        if self.duration_s <= 0:
            raise ValueError(f"duration must be positive, got {self.duration_s}")
        if self.resolution not in RESOLUTIONS:
            raise ValueError(f"unknown resolution {self.resolution!r}; choose one of {', '.join(RESOLUTIONS)}")
        unknown = [s for s in self.sensors if s not in LIDAR_KEYS]
        if unknown:
            raise ValueError(f"unknown sensor(s) {', '.join(unknown)}; the twin simulates {', '.join(LIDAR_KEYS)}")
        if self.scene.name not in SCENES:
            raise ValueError(f"unknown scene {self.scene.name!r}; choose one of {', '.join(SCENES)}")

    @property
    def columns(self) -> int:
        return RESOLUTIONS[self.resolution][0]

    @property
    def environment(self) -> str:
        return {"forest": "forest", "road": "road"}.get(self.scene.name, "indoor")

    @property
    def with_mocap(self) -> bool:
        return self.environment in ("indoor", "forest") if self.mocap is None else self.mocap

    @property
    def with_gnss(self) -> bool:
        return self.environment == "road" if self.gnss is None else self.gnss

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimConfig:
        data = dict(data)
        scene = SceneConfig(**data.pop("scene", {}))
        motion = data.pop("motion", {})
        motion = MotionConfig(**{**motion, "stop_duration_s": tuple(motion.get("stop_duration_s", (2.0, 5.0)))})
        noise = data.pop("noise", {})
        for key in ("gnss_sigma_m",):
            if key in noise:
                noise[key] = tuple(noise[key])
        for key in ("sensors", "gnss_origin"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(scene=scene, motion=motion, noise=NoiseConfig(**noise), **data)

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")


# The one spelling of a twin run's files (pipeline.sequence, the server and the viewer find runs by it).
RUN_FILES: dict[str, str] = {
    "trajectory": ".base_link.tum",  # exact base_link trajectory in the world frame (the twin's ground truth)
    "mesh": ".scene.ply",  # the scene's triangle mesh, world frame (not a point-cloud map)
    "extrinsics": ".extrinsics.json",  # sensor -> base_link as simulated
    "config": ".sim.json",  # the SimConfig plus derived facts; written last, so it marks a complete run
}


def output_paths(config: SimConfig, out_dir: Path) -> dict[str, Path]:
    """bag (a .bag file, or a ROS 2 bag folder), trajectory, mesh, extrinsics and config of a run."""
    stem = f"twin_{config.scene.name}_{config.seed}"
    out_dir = Path(out_dir)
    bag = out_dir / (f"{stem}.bag" if config.fmt == "ros1" else stem)
    return {"bag": bag, **{k: out_dir / f"{stem}{suffix}" for k, suffix in RUN_FILES.items()}}


def files_beside(bag_path: Path) -> dict[str, Path]:
    """The run files a twin bag would have beside it (whether or not they exist): a bag named
    twin_<scene>_<seed>.bag (or the ROS 2 folder twin_<scene>_<seed>) shares its stem with them."""
    bag_path = Path(bag_path)
    stem = bag_path.name[: -len(".bag")] if bag_path.name.endswith(".bag") else bag_path.name
    return {"bag": bag_path, **{k: bag_path.parent / f"{stem}{suffix}" for k, suffix in RUN_FILES.items()}}
