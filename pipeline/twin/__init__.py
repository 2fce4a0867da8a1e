"""The TIERS digital twin: procedural scenes, the platform's sensors, and bags with exact truth.

from lidarbench.pipeline.twin import SimConfig, SceneConfig, simulate
result = simulate(SimConfig(scene=SceneConfig("corridor", seed=1), duration_s=20, seed=1), Path("out"))
"""

from lidarbench.pipeline.twin.config import (
    EFFECTS,
    LIDAR_KEYS,
    RESOLUTIONS,
    SCENES,
    MotionConfig,
    NoiseConfig,
    RealismConfig,
    SceneConfig,
    SimConfig,
)
from lidarbench.pipeline.twin.simulate import SimResult, cached, output_paths, rebuild, simulate

__all__ = [
    "EFFECTS",
    "LIDAR_KEYS",
    "RESOLUTIONS",
    "SCENES",
    "MotionConfig",
    "NoiseConfig",
    "RealismConfig",
    "SceneConfig",
    "SimConfig",
    "SimResult",
    "cached",
    "output_paths",
    "rebuild",
    "simulate",
]
