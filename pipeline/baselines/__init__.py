"""SLAM/odometry baselines run here: one interface over evalio's compiled pipelines, the kiss-icp Python
package and a user's own (base.py, registry.py), fed from our bag reader, one process per run, with measured
CPU, memory and pose rate and the leaderboard's APE (run.py).

    from lidarbench.pipeline.baselines import RunRequest, run_baseline
    result = run_baseline(RunRequest("kiss-icp", bag, "OS0", Path("kiss.tum")), progress)

Names are imported lazily, so listing or validating costs no evalio import."""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "RunRequest": "lidarbench.pipeline.baselines.run",
    "RunResult": "lidarbench.pipeline.baselines.run",
    "run_baseline": "lidarbench.pipeline.baselines.run",
    "plan": "lidarbench.pipeline.baselines.run",
    "load_registry": "lidarbench.pipeline.baselines.registry",
    "Registry": "lidarbench.pipeline.baselines.registry",
    "PipelineInfo": "lidarbench.pipeline.baselines.base",
    "LidarSetup": "lidarbench.pipeline.baselines.base",
    "ImuSetup": "lidarbench.pipeline.baselines.base",
    "BaselinePipeline": "lidarbench.pipeline.baselines.base",
    "Odometry": "lidarbench.pipeline.baselines.base",
    "TIERS_LIDARS": "lidarbench.pipeline.baselines.base",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'lidarbench.pipeline.baselines' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
